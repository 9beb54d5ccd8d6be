"""``python -m mpc_track.services.cli``: the command line."""

import sys

from mpc_track.services.cli import main

sys.exit(main())
