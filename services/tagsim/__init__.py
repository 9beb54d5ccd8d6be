"""``mpc-track tag-sim``: the simulated acoustic tag and the boats' receivers, beside any MAVLink fleet.

The project's stand-in fleet (:mod:`mpc_track.services.sitl`) simulates the tag itself; real
autopilot firmware (ArduPilot Rover SITL) knows nothing about fish. This package reads each
boat's true position over a MAVLink connection of its own, pings the tag through the project's
acoustic channel to receivers carried by the boats, sends every detection as a ``$TBR`` datagram
and writes a truth log that :class:`mpc_track.services.runs.record.RunRecord` scores against.

:func:`run_tag_sim` runs it in-process (``await run_tag_sim(config, stop)``);
``python -m mpc_track.services.tagsim`` and ``mpc-track tag-sim`` run it as a process.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mpc_track.services.tagsim.config import TagSimConfig
    from mpc_track.services.tagsim.sim import TagSim, TagSimError, run_tag_sim

__all__ = ["TagSim", "TagSimConfig", "TagSimError", "run_tag_sim"]

# Loaded when asked for (PEP 562): building mpc-track's parser imports this package for
# tag-sim's options, and its modules import the fleet, MAVLink and the geodesy (0.6 s).
_HOMES = {"TagSimConfig": "config", "TagSim": "sim", "TagSimError": "sim", "run_tag_sim": "sim"}


def __getattr__(name: str):
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_HOMES[name]}"), name)
