"""``python -m mpc_track.services.tagsim``: the tag simulator (same options as ``mpc-track tag-sim``)."""

import argparse
import sys

from mpc_track.services.tagsim.cli import add_arguments, main

parser = argparse.ArgumentParser(prog="python -m mpc_track.services.tagsim",
                                 description="A simulated acoustic tag and the boats' $TBR receivers, beside any "
                                 "MAVLink fleet.")
add_arguments(parser)
sys.exit(main(parser.parse_args()))
