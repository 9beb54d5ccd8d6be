"""The duckling's physical parameters: Table I of the paper, plus the stated assumptions.

A KTH "duckling" catamaran of Ringbäck et al. (§V-A): 1.12 m × 0.72 m, 15 kg, two rear Blue
Robotics T200 thrusters, operational speed 1 m/s, maximum speed 1.5 m/s, 6S LiPo (22.2 V
nominal) of 16 or 32 Ah. What the paper does not give (added mass, yaw inertia and damping,
the thrusters' lever arm and efficiency, the hotel load) is assumed or estimated, and each
:class:`VesselParams` field says which and why.

The resistance coefficient C·A is not measured: it is calibrated so that both thrusters at
full forward thrust give exactly the maximum speed of Table I, 2 T_max = ½ ρ C A u_max².
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import MappingProxyType

from mpc_track.models.errors import ModelError

__all__ = ["DUCKLING", "HOTEL_LOAD_BREAKDOWN_W", "VesselParams"]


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
        power model, see :func:`~mpc_track.models.vessel_energy.thruster_power_w`. η = 0.30
        gives 391 W at 50 N, the T200's full-throttle ≈ 390 W at 16 V.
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
