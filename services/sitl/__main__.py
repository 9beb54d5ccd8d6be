"""``python -m mpc_track.services.sitl``: the simulated fleet (same options as ``mpc-track sitl``)."""

import argparse
import sys

from mpc_track.services.sitl.cli import add_arguments, main

parser = argparse.ArgumentParser(prog="python -m mpc_track.services.sitl",
                                 description="Simulated ArduPilot Rover boats on MAVLink, with $TBR receivers.")
add_arguments(parser)
sys.exit(main(parser.parse_args()))
