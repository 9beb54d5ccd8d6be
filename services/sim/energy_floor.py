"""The least energy any fleet can spend while its centroid stays near the target.

``energy_bound_wh`` of the summary (following the target's path at its *mean* speed) is not a
floor: a target that changes speed — the paper's target boat walks a 300 m leg at 0.8 m/s and
then hops and stops — cannot be followed closely at its mean speed. This module gives the floor
that is one, for a centroid error budget r (RMS, m):

    E_floor(r) = min over paths p(t) of  ∫ (c‖ṗ‖³ + P_h) dt
                 s.t.  mean_t ‖p(t) − x_T(t)‖² ≤ r²

with c‖u‖³ the duckling's propulsion power at speed u (:func:`mpc_track.models.vessel.propulsion_power_w`)
and P_h its hotel load. It bounds the *mean energy per boat* of any fleet whose centroid meets
the budget: each boat's propulsion power c‖v_i‖³ is convex in its velocity, so by Jensen's
inequality (1/n)Σ_i c‖v_i‖³ ≥ c‖(1/n)Σ_i v_i‖³ = c‖ċ‖³, the power of the centroid path ċ, and
every boat pays the same hotel load. (Formation changes, currents and the boats' own
dynamics only add to it.)

The problem is convex (a convex objective, one convex quadratic constraint); it is solved with
CasADi + IPOPT on a grid of ``dt_s`` (the path's speed between grid points is constant, which
only lowers the objective, so the discrete floor stays a floor up to the constraint being
checked at the grid points). ‖u‖³ is smoothed at 0 as (‖u‖² + ε²)^{3/2} − ε³ with ε = 1 mm/s.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from mpc_track.models import vessel
from mpc_track.models.errors import MpcTrackError
from mpc_track.models.target import TargetModel

__all__ = ["EnergyFloorError", "energy_floor_wh"]

_SPEED_SMOOTHING_MPS = 1e-3


class EnergyFloorError(MpcTrackError, ValueError):
    """Bad input to :func:`energy_floor_wh`, or IPOPT found no solution."""


def energy_floor_wh(target: TargetModel, duration_s: float, centroid_rms_m: float, *, dt_s: float = 2.0,
                    params: vessel.VesselParams = vessel.DUCKLING) -> float:
    """E_floor(r) of the module docstring, Wh per boat, for ``target`` over [0, ``duration_s``] s
    with the centroid's RMS error budget ``centroid_rms_m`` = r (m, ≥ 0) on a grid of ``dt_s`` s."""
    if not isinstance(target, TargetModel):
        raise EnergyFloorError(f"target must be a TargetModel, got {type(target).__name__}")
    if not (np.isfinite(duration_s) and duration_s > 0 and np.isfinite(dt_s) and 0 < dt_s <= duration_s):
        raise EnergyFloorError(f"need 0 < dt_s <= duration_s (s), got dt_s={dt_s}, duration_s={duration_s}")
    if not (np.isfinite(centroid_rms_m) and centroid_rms_m >= 0):
        raise EnergyFloorError(f"centroid_rms_m must be >= 0 (m), got {centroid_rms_m}")
    steps = int(np.ceil(duration_s / dt_s - 1e-9))
    t = np.linspace(0.0, steps * dt_s, steps + 1)
    truth = np.asarray(target.position(t), float)
    c = float(vessel.propulsion_power_w(1.0, params))  # P = c·u³, W
    p = ca.MX.sym("p", 2, steps + 1)
    u = (p[:, 1:] - p[:, :-1]) / dt_s
    eps = _SPEED_SMOOTHING_MPS
    power = c * ((ca.sum1(u**2) + eps**2) ** 1.5 - eps**3)
    objective = ca.sum2(power) * dt_s / 3600.0  # Wh of propulsion
    mean_square = ca.sumsqr(p - truth.T) / (steps + 1)
    solver = ca.nlpsol("energy_floor", "ipopt", {"x": ca.vec(p), "f": objective, "g": mean_square},
                       {"print_time": False, "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-9}})
    sol = solver(x0=truth.T.ravel(order="F"), lbg=-np.inf, ubg=float(centroid_rms_m) ** 2)
    status = solver.stats()["return_status"]
    if status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
        raise EnergyFloorError(f"IPOPT found no energy floor ({status}); try a coarser dt_s")
    hotel_wh = params.hotel_load_w * steps * dt_s / 3600.0
    return float(sol["f"]) + hotel_wh
