"""Test-wide settings. Hypothesis is derandomised so that every run is repeatable (the seeds
of the other random tests are fixed in the tests); HYPOTHESIS_PROFILE=explore lets it search
with fresh examples. This file sits at the repository root on purpose: a conftest.py in
tests/ would put tests/ on sys.path, where tests/mpc_track would shadow the package."""

import os

from hypothesis import settings

settings.register_profile("repeatable", derandomize=True, deadline=None, database=None)
settings.register_profile("explore", deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))
