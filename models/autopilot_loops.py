"""The autopilot's loops linearised, and their stability margins (python-control).

Each loop is linearised about its operating point: yaw rate about r = 0 (the quadratic yaw
damping has zero slope there), heading with the yaw-rate loop closed inside, speed about a
cruise speed u₀ (the drag's slope ρ C A u₀). The zero-order hold of the simulator's step is
modelled as a delay of half a sample (2nd-order Padé); the default gains meet
:data:`MIN_PHASE_MARGIN_DEG` and :data:`MIN_GAIN_MARGIN_DB` with the delay of the slowest step
(:data:`ANALYSIS_SAMPLE_TIME_S`) included.

python-control is imported only when an analysis function is called (≈ 0.9 s, scipy.signal and
scipy.stats with it): a simulation that never analyses its loops never pays for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from mpc_track.models.autopilot_gains import DEFAULT_GAINS, AutopilotGains, PidGains
from mpc_track.models.errors import ModelError
from mpc_track.models.vessel import DUCKLING, VesselParams

if TYPE_CHECKING:  # python-control costs ~0.9 s to import: only the loop analysis loads it
    import control

__all__ = [
    "ANALYSIS_SAMPLE_TIME_S",
    "Loop",
    "LoopMargins",
    "MIN_GAIN_MARGIN_DB",
    "MIN_PHASE_MARGIN_DEG",
    "heading_loop",
    "speed_loop",
    "stability_margins",
    "yaw_rate_loop",
]

#: Design bounds every loop must meet (a gain margin of ``inf`` meets the gain bound).
MIN_PHASE_MARGIN_DEG = 45.0
MIN_GAIN_MARGIN_DB = 6.0
#: Sample time assumed by the loop analysis: the slowest simulator step. The zero-order hold
#: is modelled as a delay of half a sample (2nd-order Padé approximation).
ANALYSIS_SAMPLE_TIME_S = 0.25


# Each function imports python-control itself (see the module docstring).
@dataclass(frozen=True)
class Loop:
    """A linearised loop: open-loop L(s) (for margins) and closed-loop reference → output."""

    name: str
    open_loop: control.TransferFunction
    closed_loop: control.TransferFunction


@dataclass(frozen=True)
class LoopMargins:
    """Stability margins and step-response figures of one loop.

    gain_margin_db is ``inf`` when the phase never crosses −180°; overshoot_pct is percent
    of the final value; settling_time_s uses the 2 % band (control.step_info).
    """

    name: str
    gain_margin_db: float
    phase_margin_deg: float
    crossover_rad_s: float
    settling_time_s: float
    overshoot_pct: float


def _hold_delay(sample_time_s: float) -> control.TransferFunction:
    """e^{−s T/2}, the zero-order hold's mean delay, as a 2nd-order Padé approximant."""
    import control

    if sample_time_s < 0 or not math.isfinite(sample_time_s):
        raise ModelError(f"sample_time_s must be finite and >= 0, got {sample_time_s!r}")
    if sample_time_s == 0:
        return control.tf([1.0], [1.0])
    num, den = control.pade(sample_time_s / 2.0, 2)
    return control.tf(num, den)


def _pi(g: PidGains) -> control.TransferFunction:
    import control

    return control.tf([g.kp, g.ki], [1.0, 0.0])


def _derivative(g: PidGains, filtered: bool = True) -> control.TransferFunction:
    import control

    if filtered:
        return control.tf([g.kd, 0.0], [g.derivative_filter_s, 1.0])
    return control.tf([g.kd, 0.0], [1.0])


def _loop(name, plant, g: PidGains, filtered_derivative: bool = True, feedforward=None) -> Loop:
    """L = (C_PI + C_D) P and T = P (F + C_PI)/(1 + (C_PI + C_D) P), D on measurement."""
    import control

    c_pi = _pi(g)
    c_all = c_pi + _derivative(g, filtered_derivative) if g.kd else c_pi
    open_loop = control.minreal(c_all * plant, verbose=False)
    forward = c_pi if feedforward is None else c_pi + feedforward
    closed = control.minreal(control.feedback(plant, c_all) * forward, verbose=False)
    return Loop(name, open_loop, closed)


def yaw_rate_loop(params: VesselParams = DUCKLING, gains: AutopilotGains = DEFAULT_GAINS,
                  sample_time_s: float = ANALYSIS_SAMPLE_TIME_S) -> Loop:
    """Inner loop, linearised about r = 0: P_r(s) = l e^{−sT/2} / (I s + N_r).

    The input is the differential thrust T_R − T_L, N; the output r, rad/s.

    (The quadratic yaw damping has zero slope at r = 0.) Closed loop: r_ref → r.
    """
    import control

    plant = control.tf([params.lever_arm_m],
                       [params.yaw_inertia_kgm2, params.yaw_damping_linear_nms])
    plant = plant * _hold_delay(sample_time_s)
    return _loop("yaw_rate", plant, gains.yaw_rate)


def heading_loop(params: VesselParams = DUCKLING, gains: AutopilotGains = DEFAULT_GAINS,
                 sample_time_s: float = ANALYSIS_SAMPLE_TIME_S) -> Loop:
    """Outer loop with the yaw-rate loop closed inside: P_ψ(s) = T_r(s)/s.

    T_r is :func:`yaw_rate_loop`'s closed loop (r_ref → r). The heading derivative acts on
    the measured yaw rate (K_d s, unfiltered). Closed loop: θ_ref → ψ (small errors, no
    saturation of r_ref, yaw priority weight ≈ 1).
    """
    import control

    inner = yaw_rate_loop(params, gains, sample_time_s).closed_loop
    plant = inner * control.tf([1.0], [1.0, 0.0])
    return _loop("heading", plant, gains.heading, filtered_derivative=False)


def speed_loop(params: VesselParams = DUCKLING, gains: AutopilotGains = DEFAULT_GAINS,
               speed_mps: float = 1.0, sample_time_s: float = ANALYSIS_SAMPLE_TIME_S) -> Loop:
    """Speed loop linearised about u₀: P_u(s) = e^{−sT/2} / (M s + ρ C A u₀).

    The input is the total thrust T_L + T_R, N; the output u, m/s.

    d(½ρCA u|u|)/du = ρ C A |u₀|; M = m(1+a). The closed loop v_ref → u includes the
    linearised feed-forward ρ C A u₀ when ``gains.speed_feedforward``.
    """
    import control

    slope = params.water_density_kgm3 * params.drag_area_m2 * abs(float(speed_mps))
    plant = control.tf([1.0], [params.surge_mass_kg, slope]) * _hold_delay(sample_time_s)
    ff = control.tf([slope], [1.0]) if gains.speed_feedforward else None
    return _loop("speed", plant, gains.speed, feedforward=ff)


def stability_margins(params: VesselParams = DUCKLING, gains: AutopilotGains = DEFAULT_GAINS,
                      sample_time_s: float = ANALYSIS_SAMPLE_TIME_S,
                      speed_mps: float = 1.0) -> dict[str, LoopMargins]:
    """Gain/phase margins (control.margin) and closed-loop step figures (control.step_info).

    Returns
    -------
    dict
        ``{"yaw_rate": LoopMargins, "heading": LoopMargins, "speed": LoopMargins}``.
    """
    import control

    out = {}
    for loop in (yaw_rate_loop(params, gains, sample_time_s),
                 heading_loop(params, gains, sample_time_s),
                 speed_loop(params, gains, speed_mps, sample_time_s)):
        gm, pm, _wcg, wcp = control.margin(loop.open_loop)
        gm_db = math.inf if (gm is None or not np.isfinite(gm)) else 20.0 * math.log10(gm)
        # control's automatic horizon misses slow, nearly cancelled poles: give one that
        # covers 8 time constants of the slowest pole.
        slowest = min(abs(p.real) for p in control.poles(loop.closed_loop) if p.real < 0)
        horizon = min(max(8.0 / slowest, 10.0), 200.0)
        info = control.step_info(loop.closed_loop, timepts=np.linspace(0.0, horizon, 20001))
        out[loop.name] = LoopMargins(loop.name, float(gm_db), float(pm), float(wcp),
                                     float(info["SettlingTime"]), float(info["Overshoot"]))
    return out
