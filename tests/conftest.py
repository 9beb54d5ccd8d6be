"""Test-wide settings.

Native code for the CasADi functions (:mod:`mpc_track.estimation.native`) is off unless a test
turns it on: its background compiler would compete for the CPU with the tests that run real
time (the fleet, the service), and the code it replaces gives the same results to the bit,
which ``tests/mpc_track/test_native.py`` checks. ``MPC_TRACK_NATIVE=1 pytest`` runs everything
with it.
"""

import os

os.environ.setdefault("MPC_TRACK_NATIVE", "0")
