"""mpc-track: formation tracking of an acoustically tagged underwater target by ASVs.

The controller layer (no I/O, no clocks): formation geometry, the potentials and flows of
Ringbäck et al. (eq. (3)–(20)), and the sampled planner that minimises V_tot every sample.
Positions are numpy ``(n, 2)`` arrays in metres, local ENU (east, north); agents are 0-based.

The plant (``mpc_track.models``, folder ``models/``) and the runtimes (``mpc_track.services``,
folder ``services/``) install under this name too. The names below are loaded on first use,
so that importing the plant alone (the simulated fleet, a notebook) does not load CasADi.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "FlowError": "mpc_track.errors",
    "Formation": "mpc_track.formation",
    "FormationError": "mpc_track.errors",
    "FormationPlanner": "mpc_track.planner",
    "MpcConfig": "mpc_track.mpc",
    "MpcTrackError": "mpc_track.errors",
    "ParameterError": "mpc_track.errors",
    "Plan": "mpc_track.planner",
    "PlannerConfig": "mpc_track.planner",
    "PlannerError": "mpc_track.errors",
    "PositionError": "mpc_track.errors",
    "PredictivePlanner": "mpc_track.mpc",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'mpc_track' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
