"""mpc-track: formation tracking of an acoustically tagged underwater target by ASVs.

The controller layer (no I/O, no clocks): formation geometry, the potentials and flows of
Ringbäck et al. (eq. (3)–(20)), and the sampled planner that minimises V_tot every sample.
Positions are numpy ``(n, 2)`` arrays in metres, local ENU (east, north); agents are 0-based.
"""

from mpc_track.errors import FormationError, MpcTrackError, ParameterError, PlannerError, PositionError
from mpc_track.formation import Formation
from mpc_track.planner import FormationPlanner, Plan

__all__ = [
    "Formation",
    "FormationError",
    "FormationPlanner",
    "MpcTrackError",
    "ParameterError",
    "Plan",
    "PlannerError",
    "PositionError",
]
