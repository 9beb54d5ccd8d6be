"""The duckling's power and energy: what a thrust costs, and what a run at constant speed costs.

One T200 drawing thrust T costs P = |T|^{3/2} / (√(2 ρ A_d) · η) (actuator-disk theory over an
overall efficiency); holding a steady speed u takes the total thrust T = ½ ρ C A u|u|, so the
propulsion power is the cube law P = c |u|³ and a run of d metres in t seconds costs c d³/t²
plus the hotel load over t. These closed forms are the planner's energy term; the time step
(:func:`mpc_track.models.vessel.step`) charges the same power, P·dt.
"""

from __future__ import annotations

import math

import numpy as np

from mpc_track.models.errors import ModelError
from mpc_track.models.vessel_params import DUCKLING, VesselParams

__all__ = [
    "electrical_power_w",
    "energy_cost_wh",
    "hotel_optimal_speed_mps",
    "propulsion_energy_wh",
    "propulsion_power_w",
    "steady_speed_mps",
    "thrust_for_speed_n",
    "thruster_power_coefficient",
    "thruster_power_w",
]


def thruster_power_w(thrust_n, params: VesselParams = DUCKLING) -> np.ndarray:
    """Electrical power drawn by one T200 producing ``thrust_n``, W.

    Actuator-disk (momentum) theory for a static propeller, divided by an overall
    efficiency::

        P = |T|^{3/2} / (√(2 ρ A_d) · η),   A_d = π D²/4

    Chosen over a fitted curve because it has the right shape (P ∝ T^{1.5}, the scaling of
    the T200's published thrust/power curves), one physically meaningful parameter, and
    holds for any propeller size. With D = 76 mm, ρ = 1000 kg/m³ and η = 0.30 it gives
    391 W at 50 N, matching the T200 datasheet (≈ 390 W at ≈ 51 N, 16 V), and 34 W at 1 kgf.
    Reverse thrust is charged like forward thrust of the same magnitude. The thrust is not
    clipped here (out-of-range values extrapolate); :func:`~mpc_track.models.vessel.step`
    clips before charging.

    Parameters
    ----------
    thrust_n : array_like
        Thrust of one thruster, N, any shape.
    params : VesselParams

    Returns
    -------
    numpy.ndarray
        Power, W, the shape of ``thrust_n``, ≥ 0.
    """
    t = np.abs(np.asarray(thrust_n, dtype=float))
    return t * np.sqrt(t) * thruster_power_coefficient(params)


def thruster_power_coefficient(params: VesselParams) -> float:
    """1/(√(2 ρ A_d) η), W/N^{1.5}: one thruster draws this times |T|^{3/2}."""
    return 1.0 / (math.sqrt(2.0 * params.water_density_kgm3 * params.disk_area_m2)
                  * params.thruster_efficiency)


def electrical_power_w(thrust_left_n, thrust_right_n,
                       params: VesselParams = DUCKLING) -> np.ndarray:
    """Total electrical power of a boat, W: P(T_L) + P(T_R) + hotel load.

    See :func:`thruster_power_w`; arrays broadcast.
    """
    return thruster_power_w(thrust_left_n, params) + thruster_power_w(thrust_right_n, params) \
        + params.hotel_load_w


def steady_speed_mps(total_thrust_n, params: VesselParams = DUCKLING) -> np.ndarray:
    """Steady surge speed under a constant total thrust, m/s: u = sign(T) √(|T| / (½ ρ C A)).

    The equilibrium of m(1+a) u̇ = T − ½ρCA u|u|. ``total_thrust_n`` is T_L + T_R, N (any
    shape); a negative thrust gives the (negative) steady reverse speed. Full forward thrust
    2 T_max gives ``params.max_speed_mps`` exactly (the calibration of C·A).
    """
    t = np.asarray(total_thrust_n, dtype=float)
    return np.sign(t) * np.sqrt(np.abs(t) / params.drag_constant_kg_per_m)


def thrust_for_speed_n(speed_mps, params: VesselParams = DUCKLING) -> np.ndarray:
    """Total thrust T_L + T_R that holds ``speed_mps`` steady, N: T = ½ ρ C A u |u|.

    Inverse of :func:`steady_speed_mps`; any shape.
    """
    u = np.asarray(speed_mps, dtype=float)
    return params.drag_constant_kg_per_m * u * np.abs(u)


def propulsion_power_w(speed_mps, params: VesselParams = DUCKLING) -> np.ndarray:
    """Electrical thruster power to hold a steady speed, both thrusters sharing equally, W.

    P = 2 P_1(T(u)/2) = 2 (k u²/2)^{3/2} / (√(2ρA_d) η) = c |u|³ with k = ½ρCA: the cube law
    that follows from the paper's R = ½ρCAv² (§IV-A) and momentum theory.
    """
    return 2.0 * thruster_power_w(0.5 * thrust_for_speed_n(speed_mps, params), params)


def _speed_from_run(distance_m, duration_s, params: VesselParams) -> tuple[np.ndarray, np.ndarray]:
    d = np.asarray(distance_m, dtype=float)
    t = np.asarray(duration_s, dtype=float)
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(t))):
        raise ModelError("distance_m and duration_s must be finite")
    if np.any(d < 0.0):
        raise ModelError(f"distance_m must be >= 0, got min {float(np.min(d))} m")
    if np.any(t <= 0.0):
        raise ModelError(f"duration_s must be > 0, got min {float(np.min(t))} s")
    try:
        u = d / t
    except ValueError as exc:  # shapes that do not broadcast
        raise ModelError(f"distance_m {d.shape} and duration_s {t.shape} do not broadcast") from exc
    if np.any(u > params.max_speed_mps * (1.0 + 1e-9)):
        raise ModelError(
            f"the run needs {float(np.max(u)):.4g} m/s, above the maximum speed "
            f"{params.max_speed_mps} m/s: give a longer duration_s or a shorter distance_m"
        )
    return u, t


def propulsion_energy_wh(distance_m, duration_s, params: VesselParams = DUCKLING) -> np.ndarray:
    """Thruster energy to cover ``distance_m`` in ``duration_s`` at constant speed, Wh.

    E = P_prop(u) · t / 3600 with u = d / t and P_prop of :func:`propulsion_power_w`
    (= c d³/t², no hotel load). Arrays broadcast; the result has the broadcast shape.

    Raises
    ------
    ModelError
        Negative distance, non-positive duration, non-finite input, or u above
        ``params.max_speed_mps``.
    """
    u, t = _speed_from_run(distance_m, duration_s, params)
    return propulsion_power_w(u, params) * t / 3600.0


def energy_cost_wh(distance_m, duration_s, params: VesselParams = DUCKLING) -> np.ndarray:
    """Electrical energy to cover ``distance_m`` in ``duration_s`` at constant speed, Wh.

    E = (P_prop(d/t) + P_hotel) · t / 3600 — :func:`propulsion_energy_wh` plus the hotel
    load over the duration. For a fixed distance it is c d u² + P_hotel d / u, minimal at
    :func:`hotel_optimal_speed_mps` and increasing above it. Pure function of numpy arrays
    (broadcast), for the planner's energy term.

    Raises
    ------
    ModelError
        Negative distance, non-positive duration, non-finite input, or a speed d/t above
        ``params.max_speed_mps`` (the message names it).
    """
    u, t = _speed_from_run(distance_m, duration_s, params)
    return (propulsion_power_w(u, params) + params.hotel_load_w) * t / 3600.0


def hotel_optimal_speed_mps(params: VesselParams = DUCKLING) -> float:
    """Speed minimising energy per metre, m/s: argmin (c u³ + P_h)/u = (P_h / (2c))^{1/3}.

    c = :func:`propulsion_power_w` (1 m/s). 0.28 m/s for the default duckling.
    """
    c = float(propulsion_power_w(1.0, params))
    return (params.hotel_load_w / (2.0 * c)) ** (1.0 / 3.0)

