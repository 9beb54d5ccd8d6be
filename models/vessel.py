"""The duckling: hull, quadratic resistance, two T200 thrusters, battery and energy.

A 3-DOF planar model of the KTH "duckling" catamaran of Ringbäck et al., Table I (§V-A):
1.12 m × 0.72 m, 15 kg, two rear Blue Robotics T200 thrusters, operational speed 1 m/s,
maximum speed 1.5 m/s, 6S LiPo (22.2 V nominal) of 16 or 32 Ah.

Units: positions ``(n, 2)`` metres in local ENU (east, north); headings radians ENU
(0 = east, counter-clockwise positive); yaw rate rad/s (positive = counter-clockwise);
speeds m/s; thrust N; power W; energy Wh; time s. Every per-boat quantity is an array of
shape ``(n,)``; every function is vectorised across boats and never modifies its inputs.

Equations (per boat, surge u, heading ψ, yaw rate r, thrusts T_L, T_R)::

    m (1 + a) u̇ = T_L + T_R − ½ ρ C A · u |u|                (paper §IV-A, R = ½ρCAv²)
    I ṙ        = l (T_R − T_L) − (N_r + N_rr |r|) r
    ψ̇          = r
    ẋ          = u (cos ψ, sin ψ) + v_current

Sway is neglected: a catamaran with two deep, slender hulls has a large sway resistance and
the autopilot turns it towards its waypoint, so the velocity through the water is taken to
lie along the heading. Water currents add to the velocity over ground (``current_mps``).

The resistance coefficient C·A is not measured: it is calibrated so that both thrusters at
full forward thrust give exactly the maximum speed of Table I, 2 T_max = ½ ρ C A u_max².
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

# ModelError is shared by all plant models (target, acoustics, vessel, autopilot); it lives in
# mpc_track.models.errors and is re-exported here, so mpc_track.models.vessel.ModelError is the same class.
from mpc_track.models.errors import ModelError

__all__ = [
    "DUCKLING",
    "HOTEL_LOAD_BREAKDOWN_W",
    "ModelError",
    "VesselParams",
    "VesselState",
    "electrical_power_w",
    "energy_cost_wh",
    "hotel_optimal_speed_mps",
    "propulsion_energy_wh",
    "propulsion_power_w",
    "steady_speed_mps",
    "step",
    "thrust_for_speed_n",
    "thruster_power_w",
    "wrap_angle",
]


#: The duckling's constant electrical load besides the thrusters, W (estimates, not measured):
#: Raspberry Pi 3 Model B running DUNE (≈1.4 W idle, ≈3.7 W loaded: 3.5 W),
#: Ubiquiti Bullet M5Ti radio (6 W maximum per its datasheet, ≈4.5 W linked and streaming),
#: Thelma Biotel TBR 700 RT receiver in real-time mode (0.5 W),
#: custom Arduino Due MCU with GPS and IMU (1.5 W). Total 10 W.
HOTEL_LOAD_BREAKDOWN_W = MappingProxyType(
    {
        "Raspberry Pi 3 Model B": 3.5,
        "Ubiquiti Bullet M5Ti": 4.5,
        "Thelma Biotel TBR 700 RT": 0.5,
        "Arduino Due MCU + GPS + IMU": 1.5,
    }
)


@dataclass(frozen=True)
class VesselParams:
    """Physical parameters of one duckling (Table I of the paper plus stated assumptions).

    Parameters
    ----------
    length_m, breadth_m : float
        Hull length and breadth, Table I: 1.12 m and 0.72 m.
    mass_kg : float
        Displacement, Table I: 15 kg.
    added_mass_factor : float
        Surge added mass as a fraction of the mass, a (m_surge = m (1 + a)); 0.1 is typical
        of slender hulls in surge (assumed).
    yaw_inertia_kgm2 : float
        Yaw moment of inertia I including added inertia, kg m². The rigid-body value of a
        uniform 1.12 m × 0.72 m plate of 15 kg is m (L² + B²)/12 = 2.22 kg m²; +20 % added
        inertia gives 2.7 kg m² (assumed).
    yaw_damping_linear_nms : float
        Linear yaw damping N_r, N m s/rad (assumed; sets the yaw time constant I/N_r ≈ 0.9 s).
    yaw_damping_quadratic_nms2 : float
        Quadratic yaw damping N_rr, N m s²/rad². Cross-flow drag of two demihulls of draft
        ≈ 5 cm, C_D ≈ 1: ρ C_D d (L/2)⁴ ≈ 5 N m s² (estimate).
    lever_arm_m : float
        Half the track between the two thrusters (hull centrelines), l, m: 0.30 m (assumed
        from the 0.72 m breadth). Yaw moment = l (T_R − T_L).
    max_thrust_n : float
        Maximum forward thrust of one T200, N. The T200 datasheet gives 5.25 kgf (51.5 N)
        at 16 V; we assume the ESCs limit the 6S pack to the 16 V rating: 50 N.
    max_reverse_thrust_n : float
        Maximum reverse thrust of one T200, N (datasheet 4.1 kgf = 40 N at 16 V): 40 N.
    prop_diameter_m : float
        T200 propeller diameter, 76 mm; actuator-disk area A_d = π D²/4.
    thruster_efficiency : float
        Overall (motor × ESC × propeller figure of merit) efficiency η of the actuator-disk
        power model, see :func:`thruster_power_w`. η = 0.30 gives 391 W at 50 N, the T200's
        full-throttle ≈ 390 W at 16 V.
    operational_speed_mps, max_speed_mps : float
        Table I: 1 m/s and 1.5 m/s. ``max_speed_mps`` calibrates the resistance.
    water_density_kgm3 : float
        ρ, kg/m³: 1000 (fresh or brackish water; use 1025 for sea water).
    battery_voltage_v, battery_capacity_ah : float
        6S LiPo, 22.2 V nominal; 16 Ah (Table I: 16 or 32 Ah).
    hotel_load_w : float
        Constant electrical load besides the thrusters, W; default the sum of
        :data:`HOTEL_LOAD_BREAKDOWN_W` (10 W).

    Raises
    ------
    ModelError
        If a value is not finite, not positive where it must be, or inconsistent
        (``max_speed_mps < operational_speed_mps``, ``lever_arm_m > breadth_m / 2``,
        ``thruster_efficiency`` outside (0, 1]).
    """

    length_m: float = 1.12
    breadth_m: float = 0.72
    mass_kg: float = 15.0
    added_mass_factor: float = 0.10
    yaw_inertia_kgm2: float = 2.7
    yaw_damping_linear_nms: float = 3.0
    yaw_damping_quadratic_nms2: float = 5.0
    lever_arm_m: float = 0.30
    max_thrust_n: float = 50.0
    max_reverse_thrust_n: float = 40.0
    prop_diameter_m: float = 0.076
    thruster_efficiency: float = 0.30
    operational_speed_mps: float = 1.0
    max_speed_mps: float = 1.5
    water_density_kgm3: float = 1000.0
    battery_voltage_v: float = 22.2
    battery_capacity_ah: float = 16.0
    hotel_load_w: float = field(default=float(sum(HOTEL_LOAD_BREAKDOWN_W.values())))

    def __post_init__(self) -> None:
        positive = (
            "length_m", "breadth_m", "mass_kg", "yaw_inertia_kgm2", "yaw_damping_linear_nms",
            "lever_arm_m", "max_thrust_n", "max_reverse_thrust_n", "prop_diameter_m",
            "thruster_efficiency", "operational_speed_mps", "max_speed_mps",
            "water_density_kgm3", "battery_voltage_v", "battery_capacity_ah",
        )
        non_negative = ("added_mass_factor", "yaw_damping_quadratic_nms2", "hotel_load_w")
        for name in positive + non_negative:
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ModelError(f"VesselParams.{name} must be a number, got {value!r}") from None
            if not math.isfinite(value):
                raise ModelError(f"VesselParams.{name} must be finite, got {value}")
            if name in positive and value <= 0.0:
                raise ModelError(f"VesselParams.{name} must be > 0, got {value}")
            if name in non_negative and value < 0.0:
                raise ModelError(f"VesselParams.{name} must be >= 0, got {value}")
            object.__setattr__(self, name, value)
        if self.thruster_efficiency > 1.0:
            raise ModelError(
                f"VesselParams.thruster_efficiency is an efficiency in (0, 1], got "
                f"{self.thruster_efficiency}"
            )
        if self.max_speed_mps < self.operational_speed_mps:
            raise ModelError(
                f"VesselParams.max_speed_mps ({self.max_speed_mps}) is below "
                f"operational_speed_mps ({self.operational_speed_mps})"
            )
        if self.lever_arm_m > self.breadth_m / 2.0:
            raise ModelError(
                f"VesselParams.lever_arm_m ({self.lever_arm_m} m) puts the thrusters outside "
                f"the hull: it must be <= breadth_m / 2 = {self.breadth_m / 2.0} m"
            )

    # --- derived quantities ---------------------------------------------------------------
    @property
    def drag_area_m2(self) -> float:
        """C·A, m², calibrated from 2 T_max = ½ ρ C A u_max² (full thrust ⇒ max speed)."""
        return 2.0 * self.max_thrust_n / (0.5 * self.water_density_kgm3 * self.max_speed_mps**2)

    @property
    def drag_constant_kg_per_m(self) -> float:
        """k = ½ ρ C A, kg/m, so that the resistance is R = k u |u| (N)."""
        return 0.5 * self.water_density_kgm3 * self.drag_area_m2

    @property
    def surge_mass_kg(self) -> float:
        """m (1 + a), kg: mass plus surge added mass."""
        return self.mass_kg * (1.0 + self.added_mass_factor)

    @property
    def disk_area_m2(self) -> float:
        """Actuator-disk area of one propeller A_d = π D²/4, m²."""
        return math.pi * self.prop_diameter_m**2 / 4.0

    @property
    def battery_energy_wh(self) -> float:
        """Nominal battery energy V·Ah, Wh (355 Wh for 16 Ah, 710 Wh for 32 Ah)."""
        return self.battery_voltage_v * self.battery_capacity_ah

    @property
    def max_differential_thrust_n(self) -> float:
        """Largest |T_R − T_L|, N: one thruster full forward, the other full reverse."""
        return self.max_thrust_n + self.max_reverse_thrust_n


#: The duckling of Table I with the assumptions documented in :class:`VesselParams`.
DUCKLING = VesselParams()


# --- power and energy ---------------------------------------------------------------------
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
    clipped here (out-of-range values extrapolate); :func:`step` clips before charging.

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
    return t * np.sqrt(t) * _power_coefficient(params)


def _power_coefficient(params: VesselParams) -> float:
    """1/(√(2 ρ A_d) η), W/N^{1.5}."""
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


# --- state and time step ------------------------------------------------------------------
def _vector(value, n: int, name: str) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ModelError(f"{name} must be a scalar or have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"{name} contains NaN or infinite values")
    return arr


@dataclass(frozen=True, eq=False)
class VesselState:
    """State of n boats at one instant. Arrays are owned by the state (copied on construction).

    Attributes
    ----------
    positions : numpy.ndarray, shape (n, 2)
        Position, m, local ENU (east, north).
    headings_rad : numpy.ndarray, shape (n,)
        Heading ψ, rad, ENU (0 = east, counter-clockwise), wrapped to (−π, π].
    surge_mps : numpy.ndarray, shape (n,)
        Surge speed through the water u, m/s (negative = astern).
    yaw_rate_rad_s : numpy.ndarray, shape (n,)
        Yaw rate r, rad/s, counter-clockwise positive.
    energy_used_wh : numpy.ndarray, shape (n,)
        Electrical energy drawn from the battery so far, Wh.
    battery_wh : numpy.ndarray, shape (n,)
        Energy left in the battery, Wh, ≥ 0. A boat with 0 is dead: no thrust, no hotel load.
    power_w : numpy.ndarray, shape (n,)
        Mean electrical power over the last step, W (0 for a fresh state).

    Use :meth:`initial` to build a fleet at rest with full batteries.
    """

    positions: np.ndarray
    headings_rad: np.ndarray
    surge_mps: np.ndarray
    yaw_rate_rad_s: np.ndarray
    energy_used_wh: np.ndarray
    battery_wh: np.ndarray
    power_w: np.ndarray | None = None

    def __post_init__(self) -> None:
        pos = np.array(self.positions, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 1:
            raise ModelError(f"positions must have shape (n, 2) with n >= 1, got {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise ModelError("positions contain NaN or infinite values")
        n = pos.shape[0]
        object.__setattr__(self, "positions", pos)
        for name in ("headings_rad", "surge_mps", "yaw_rate_rad_s", "energy_used_wh", "battery_wh"):
            object.__setattr__(self, name, _vector(getattr(self, name), n, name))
        power = 0.0 if self.power_w is None else self.power_w
        object.__setattr__(self, "power_w", _vector(power, n, "power_w"))
        object.__setattr__(self, "headings_rad", wrap_angle(self.headings_rad))
        if np.any(self.battery_wh < 0.0):
            raise ModelError("battery_wh must be >= 0 (0 means empty)")
        if np.any(self.energy_used_wh < 0.0):
            raise ModelError("energy_used_wh must be >= 0")

    @classmethod
    def initial(cls, positions, headings_rad=0.0, params: VesselParams = DUCKLING, *,
                surge_mps=0.0, yaw_rate_rad_s=0.0, battery_wh=None) -> VesselState:
        """A fleet at ``positions`` (n, 2) m with ``headings_rad`` (scalar or (n,), rad ENU), at rest
        unless ``surge_mps``/``yaw_rate_rad_s`` are given, nothing used, batteries full
        (``params.battery_energy_wh``) unless ``battery_wh`` (scalar or (n,), Wh) is given."""
        pos = np.array(positions, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 1:
            raise ModelError(f"positions must have shape (n, 2) with n >= 1, got {pos.shape}")
        n = pos.shape[0]
        battery = params.battery_energy_wh if battery_wh is None else battery_wh
        return cls(pos, _vector(headings_rad, n, "headings_rad"), _vector(surge_mps, n, "surge_mps"),
                   _vector(yaw_rate_rad_s, n, "yaw_rate_rad_s"), np.zeros(n), _vector(battery, n, "battery_wh"))

    @classmethod
    def _trusted(cls, positions, heading, surge, yaw_rate, used, battery, power) -> VesselState:
        # Fast path for step(): the arrays are fresh, of the right shape and finite.
        self = object.__new__(cls)
        self.__dict__.update(positions=positions, headings_rad=heading, surge_mps=surge,
                             yaw_rate_rad_s=yaw_rate, energy_used_wh=used, battery_wh=battery,
                             power_w=power)
        return self

    @property
    def n(self) -> int:
        """Number of boats."""
        return self.positions.shape[0]

    @property
    def alive(self) -> np.ndarray:
        """(n,) bool: the battery is not empty."""
        return self.battery_wh > 0.0

    @property
    def velocity_mps(self) -> np.ndarray:
        """(n, 2) velocity through the water u (cos ψ, sin ψ), m/s ENU (add the current for
        the velocity over ground)."""
        return self.surge_mps[:, None] * np.column_stack([np.cos(self.headings_rad),
                                                          np.sin(self.headings_rad)])


def wrap_angle(angle_rad):
    """Wrap angles to (−π, π], rad (any shape; a new array)."""
    return np.pi - np.remainder(np.pi - np.asarray(angle_rad, dtype=float), 2.0 * np.pi)



def step(state: VesselState, thrust_left_n, thrust_right_n, dt_s: float,
         current_mps=(0.0, 0.0), *, params: VesselParams = DUCKLING) -> VesselState:
    """Advance n boats by one fixed step ``dt_s`` under thrusts held constant over the step.

    Thrusts are clipped to [−T_rev, T_max] = [−``max_reverse_thrust_n``, ``max_thrust_n``]
    (what the ESC can deliver; documented clamp). Electrical power P = P(T_L) + P(T_R) +
    P_hotel (:func:`electrical_power_w`) is integrated as P·dt. If the battery holds less
    than P·dt, the boat runs for the fraction f = E_batt/(P·dt) of the step (mean thrust
    f·T) and its battery ends at exactly 0; an empty boat gets no thrust and coasts to a stop
    under the drag.

    Integration (semi-implicit, second order near equilibrium, stable for any dt; used at
    dt ≤ 0.25 s)::

        u⁺ = (u + dt (T_L + T_R)/M) / (1 + dt k |u| / M)               M = m(1+a), k = ½ρCA
        r⁺ = (r (1 − dt N_r/2I) + dt l (T_R − T_L)/I) / (1 + dt (N_r/2 + N_rr |r|)/I)
        ψ⁺ = ψ + dt (r + r⁺)/2
        x⁺ = x + dt [(u e(ψ) + u⁺ e(ψ⁺))/2 + v_c],   e(ψ) = (cos ψ, sin ψ)

    The quadratic drag k u|u| is taken as k|u| u⁺ (the trapezoid rule of its linearisation),
    so the steady state k u|u| = T is exact for any dt.

    Parameters
    ----------
    state : VesselState
        n boats.
    thrust_left_n, thrust_right_n : array_like, shape (n,) or scalar
        Commanded thrust of the left (port) and right (starboard) thrusters, N.
    dt_s : float
        Time step, s, > 0.
    current_mps : array_like, shape (2,) or (n, 2)
        Water current (east, north), m/s; default none.
    params : VesselParams

    Returns
    -------
    VesselState
        The state after ``dt_s``; ``power_w`` is the mean electrical power over the step.

    Raises
    ------
    ModelError
        Non-positive or non-finite ``dt_s``; thrusts or current of the wrong shape or not
        finite.
    """
    dt = float(dt_s)
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ModelError(f"dt_s must be a finite time step > 0 s, got {dt_s!r}")
    n = state.positions.shape[0]
    left = _per_boat(thrust_left_n, n)
    right = _per_boat(thrust_right_n, n)
    if left is None or right is None:
        raise ModelError(
            f"thrust_left_n and thrust_right_n must have shape ({n},), got "
            f"{np.shape(thrust_left_n)} and {np.shape(thrust_right_n)}"
        )
    if not math.isfinite(sum(left) + sum(right)):
        raise ModelError("thrust_left_n / thrust_right_n contain NaN or infinite values")
    cur = np.asarray(current_mps, dtype=float)
    if cur.shape == (2,):
        current = [cur.tolist()] * n
    elif cur.shape == (n, 2):
        current = cur.tolist()
    else:
        raise ModelError(f"current_mps must have shape (2,) or ({n}, 2), got {cur.shape}")
    if not math.isfinite(sum(cur.ravel().tolist())):
        raise ModelError("current_mps contains NaN or infinite values")

    # Plain floats, one boat at a time: for a handful of boats this is ~10x cheaper than
    # numpy's per-call overhead on (n,) arrays, and it evaluates the very same expressions
    # (same operations in the same order) as the vectorised form in the docstring.
    c = _step_constants(params)
    t_rev, t_max = c.max_reverse_thrust_n, c.max_thrust_n
    hours = dt / 3600.0
    surge_gain = dt / c.surge_mass_kg
    surge_drag = dt * c.drag_k / c.surge_mass_kg
    half_lin = 0.5 * dt * c.yaw_damping_linear_nms / c.yaw_inertia_kgm2
    yaw_gain = dt * c.lever_arm_m / c.yaw_inertia_kgm2
    yaw_drag = dt * c.yaw_damping_quadratic_nms2 / c.yaw_inertia_kgm2
    half = 0.5 * dt
    pi, two_pi, cos, sin, sqrt = math.pi, 2.0 * math.pi, math.cos, math.sin, math.sqrt

    positions, headings, surges, yaw_rates, used, batteries, powers = [], [], [], [], [], [], []
    for (x, y), psi, u, r, spent, battery, tl, tr, (cx, cy) in zip(
            state.positions.tolist(), state.headings_rad.tolist(), state.surge_mps.tolist(),
            state.yaw_rate_rad_s.tolist(), state.energy_used_wh.tolist(), state.battery_wh.tolist(),
            left, right, current):
        # Conditional expressions rather than min/max calls: the same clip, half the cost.
        tl = t_max if tl > t_max else (-t_rev if tl < -t_rev else tl)
        tr = t_max if tr > t_max else (-t_rev if tr < -t_rev else tr)
        # Energy: P·dt, limited by what the battery holds (fraction f of the step powered).
        al, ar = abs(tl), abs(tr)
        power = (al * sqrt(al) + ar * sqrt(ar)) * c.power_coefficient + c.hotel_load_w
        need_wh = power * hours
        frac = battery / (need_wh if need_wh > 1e-300 else 1e-300)
        frac = frac if frac < 1.0 else 1.0
        used_wh = frac * need_wh
        # Surge: quadratic drag taken semi-implicitly (exact steady state, A-stable).
        u_new = (u + surge_gain * frac * (tl + tr)) / (1.0 + surge_drag * abs(u))
        # Yaw: linear damping by the trapezoid rule, quadratic damping semi-implicitly.
        r_new = (r * (1.0 - half_lin) + yaw_gain * frac * (tr - tl)) / (
            1.0 + half_lin + yaw_drag * abs(r))
        psi_new = psi + half * (r + r_new)
        positions.append((x + half * (u * cos(psi) + u_new * cos(psi_new)) + dt * cx,
                          y + half * (u * sin(psi) + u_new * sin(psi_new)) + dt * cy))
        headings.append(pi - (pi - psi_new) % two_pi)  # wrap to (−π, π]
        surges.append(u_new)
        yaw_rates.append(r_new)
        used.append(spent + used_wh)
        battery -= used_wh
        batteries.append(battery if battery > 0.0 else 0.0)
        powers.append(frac * power)

    return VesselState._trusted(np.array(positions), np.array(headings), np.array(surges),
                                np.array(yaw_rates), np.array(used), np.array(batteries),
                                np.array(powers))


def _per_boat(value, n: int) -> list[float] | None:
    """A scalar or an (n,) array_like as n floats; ``None`` if it has another shape."""
    arr = np.asarray(value, dtype=float)
    if arr.shape == (n,):
        return arr.tolist()
    if arr.ndim == 0:
        return [float(arr)] * n
    return None


@dataclass(frozen=True)
class _StepConstants:
    """The parameters :func:`step` reads, as plain floats (derived ones computed once)."""

    max_thrust_n: float
    max_reverse_thrust_n: float
    power_coefficient: float
    hotel_load_w: float
    surge_mass_kg: float
    drag_k: float
    yaw_inertia_kgm2: float
    yaw_damping_linear_nms: float
    yaw_damping_quadratic_nms2: float
    lever_arm_m: float


def _step_constants(params: VesselParams) -> _StepConstants:
    # Cached on the (frozen) params object itself: no hashing of its 18 fields per step.
    constants = params.__dict__.get("_step_constants")
    if constants is None:
        constants = _StepConstants(
            params.max_thrust_n, params.max_reverse_thrust_n, _power_coefficient(params),
            params.hotel_load_w, params.surge_mass_kg, params.drag_constant_kg_per_m,
            params.yaw_inertia_kgm2, params.yaw_damping_linear_nms,
            params.yaw_damping_quadratic_nms2, params.lever_arm_m)
        object.__setattr__(params, "_step_constants", constants)
    return constants
