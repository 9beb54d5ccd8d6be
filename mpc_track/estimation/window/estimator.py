"""A sliding-window robust least-squares estimator of the tag from its times of arrival (in the
spirit of YAPS, Baktoft et al. 2017, but online over the last K pings).

Why a window: with three receivers one ping gives two range differences for two position
unknowns, so a late (multipath) arrival cannot be seen in its own ping — only from the pings
around it, through the target's motion. At every ping the estimator re-solves one robust
least-squares problem over the last K pings, so whether an arrival was late is decided again
as later pings come in (not once per ping, as the cascade's gates do).

Unknowns, per kept ping k (oldest first): position x_k (2,) m, velocity v_k (2,) m/s and the
emission time as a range e_k = c (t_k − τ_k) m; z = (x_0, v_0, e_0, …) of shape (5K,).

Residuals, each N(0, 1) under the model:

* arrivals a_kj = (c (toa_kj − τ_k) − e_k − ρ(x_k, s_kj, h_k)) / σ, through the negative
  log-likelihood of a **late-only** mixture (direct N(0, 1), late uniform over [0, w]): C¹, ≈ a²
  for small a, flat for a late arrival, which then loses all pull and is flagged;
* the motion between pings, whitened by the constant-velocity model's F and Q, through a two-q
  mixture (steady swimming or a manoeuvre);
* with a stable burst interval, the emissions tied together by it; a prior on the oldest state
  from the pings that left the window (their arrival cost, a Schur complement).

Each ping: a warm Levenberg–Marquardt solve from the last solution (one CasADi call per step,
:mod:`~mpc_track.estimation.window.levenberg`), then, when the fit is poor or ambiguous, searches from
other starts (the other root of the newest fix, a turn, late arrivals) with scipy's MINPACK.
The alternatives found are kept as hypotheses and weighed by their evidence (cost + ln det of
the Gauss–Newton information, Laplace's −2 ln posterior mass); the estimate is the newest state
of the best, with a covariance that covers the competitive ones.

The mechanisms in full, their maths and the measurements that decided them (seeds, before and
after): docs/window-estimator.md, by section ("Burst interval", "One arrival", "Late delays",
"Each ping", "Starts", "Hypotheses", "Estimate", "Clock offsets with the interval", "The
hypotheses' temperature").
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import leastsq
from scipy.stats import chi2

from mpc_track.errors import EstimationError
from mpc_track.estimation.core.channel import AssumedChannel
from mpc_track.estimation.core.checks import as_finite, coincident_pair, collinear, set_integer, set_number, set_tag_id
from mpc_track.estimation.core.crlb import BiasConsider, single_ping_covariance
from mpc_track.estimation.core.estimate import Estimate
from mpc_track.estimation.core.grouping import Ping, pings_of_tag
from mpc_track.estimation.core.spd import SpdFactor, log_det, spd_factor, spd_solve
from mpc_track.estimation.core.state import constant_velocity_model
from mpc_track.estimation.core.tdoa import solve_fix
from mpc_track.estimation.window.levenberg import levenberg_marquardt
from mpc_track.estimation.window.residuals import RIDGE, Posterior, ResidualEvaluator, pack_parameters

__all__ = ["WindowConfig", "WindowEstimator", "huber", "late_epsilon", "late_mixture", "manoeuvre_mixture",
           "mixture_moments", "range_sigma_m"]
MOTION_LOSSES = ("mixture", "huber")

COUNTERS = ("pings", "skipped", "stale", "merged", "other_tags", "late", "reinit", "cold_solves",
            "not_converged", "no_fix", "switches")
_STATE = 5  # unknowns per ping: x (2), v (2), e (1)
_MERGE_S = 1.0  # two pings of one tag whose emissions are closer than this are one ping (pings are ~8 s apart)
_LOWER = np.tri(4)  # the lower triangle of a (4, 4) factor
_XTOL = _FTOL = 1e-4  # the solvers' tolerances on the scaled step and on the relative reduction of the cost
# ε of the tolerant start: arrivals up to 6 σ late count as direct (exp(−6²/2))
_TOLERANT_EPSILON = math.exp(-18.0)
_PRIOR_ARRIVALS = 30.0  # weight of the assumed multipath probability, in arrivals (_adapted_epsilon)
_MAX_MULTIPATH = 0.3  # the largest multipath probability the estimator adapts to
# the late delays' Pareto prior, in late arrivals (_late_width_s): with 1, the width before
# any late arrival is the channel's longest multipath delay, and a late arrival's delay weighs
# as much as the whole prior
_DELAY_PRIOR_WEIGHT = 1.0
# two pings' first arrivals are spaced as their emissions to within this (their receivers'
# travel times differ by less with receivers within ~700 m); a farther gap breaks the interval
_INTERVAL_TOLERANCE_S = 0.5
# a new track's newest position agrees with the last ping's, carried to it, within this χ²(2)
# quantile (0.99) of their summed covariances (conservative: the two solves share pings)
_CONFIRM_GATE = float(chi2.ppf(0.99, 2))
# the newest ping's local variance factor (_local_variance_factor): applied above this, about
# the 95th percentile of χ²(2)/2 under the model, and only with this much redundancy
_LOCAL_SIGNIFICANT = 3.0
_LOCAL_MIN_REDUNDANCY = 0.5
# the hypotheses' evidence excess read as less decisive for the covariance (docs/window-estimator.md)
_HYPOTHESIS_TEMPERATURE = 4.0
# a hypothesis competes with the solution for a new track's confirmation while its evidence excess
# is at most this (docs/window-estimator.md, "Estimate")
_COMPETING_EXCESS = 16.0


@dataclass(frozen=True)
class WindowConfig:
    """Settings of :class:`WindowEstimator` (validated on construction); the channel it assumes
    (c, the noise levels, the multipath prior, the longest delay, the range gate, the grouping
    slack, the consider biases) is its :class:`~mpc_track.estimation.core.channel.AssumedChannel`.

    Parameters
    ----------
    window_pings : int
        K, pings kept in the window, ≥ 3. Ten pings (≈ 80 s) see a late arrival from five pings
        on either side of it once it is in the middle of the window, and bridge a receiver's
        dropout of several pings. Against eight, paper-r50-harsh's median RMSE went 4.12 →
        3.88 m (nine: 3.97; twelve: 3.88), detection 0.7 2.97 → 2.88 m, random tag intervals
        in harsh water 7.12 → 6.87 m, and no condition of benchmarks/robustness.py got worse
        in RMSE, seeds above 25 m or estimates outside 3σ (20 seeds each) — but random-interval
        harsh water's worst re-acquisition went 5 → 8 samples (one seed; the fish outside the
        boats for six of them); a ping's update costs 8 % more at the median, 40 % more at the
        95th percentile (benchmarks/estimation.py, interleaved).
    min_pings : int
        Pings in the window before the estimate is valid, 2 ≤ ``min_pings`` ≤ K.
    process_noise_psd : float
        q of the constant-velocity model, m²/s³, > 0.
    motion_loss : {"mixture", "huber"}
        The loss of the whitened motion residual u (4,) of a step: "mixture", the negative
        log-likelihood of "quiet (q) or manoeuvring (``maneuver_psd``)" (docs/window-estimator.md); "huber",
        Huber's loss with κ = ``maneuver_huber`` on each component.
    maneuver_huber : float
        κ of the Huber loss, > 0 (σ units).
    maneuver_psd : float
        q_m of the manoeuvre component, m²/s³, > ``process_noise_psd`` (the cascade's 0.05:
        a velocity change of √(0.05 · 8) ≈ 0.6 m/s (1σ) between pings).
    maneuver_probability : float
        p_m, prior probability that a step is a manoeuvre, in (0, 1). 0.02 (one step in 50):
        the paper's path stops or turns every minute or two; 0.1 made a late arrival in a
        two-receiver ping too cheap to read as a turn (benchmarks/robustness.py).
    initial_position_sigma_m, initial_velocity_sigma_mps : float
        The broad prior of the first state (and of a cold solve) around the fix: m, m/s.
        0.5 m/s per component: a fish cruises at 0.3–0.8 m/s; with 1 m/s a late arrival in
        the second ping could start the track at 1–2 m/s (benchmarks/robustness.py: slightly
        fewer runs above 25 m with multipath).
    max_speed_mps : float
        Fastest plausible target, m/s (the speed limit and the validity test).
    speed_limit_sigma_mps : float
        σ_v of the speed-limit residual, m/s, > 0.
    max_position_sigma_m : float
        √trace of the position covariance beyond which the estimate is invalid, m.
    confirm_sigma_m : float
        √trace of the position covariance up to which a new track may be confirmed, m, > 0:
        a first lock from a poor geometry (the target at the formation's edge, two-receiver
        pings) is not taken; the tracker steers the formation to the coarse estimate meanwhile
        (:class:`~mpc_track.tracker.Tracker`). With 10 m, paper-r50-harsh's seed whose first
        lock came 26 m off at σ 13 m waited two pings and locked 1.6 m off.
    max_late_fraction : float
        Largest fraction of flagged arrivals in the window of a valid estimate, in (0, 1].
    restart_probability : float
        χ²(4) quantile of the restart test, in (0, 1).
    max_evaluations : int
        Residual evaluations allowed per solve, ≥ 5.
    variance_factor : bool
        Scale the reported covariance by max(1, σ̂₀²), the a-posteriori variance factor of the
        window's fit (see ``_variance_factor``), and the newest state's by its own rows' when
        they misfit significantly (``_local_variance_factor``).
    hypotheses : int
        Alternative solutions of the window kept beside the chosen one and propagated with
        every ping (docs/window-estimator.md), ≥ 0 (0: none).
    hypothesis_cost_margin : float
        An alternative is kept while its evidence (docs/window-estimator.md, "Hypotheses") exceeds the
        chosen one's by at most this, > 0 (measured when they were weighed by cost alone; 36:
        down to a weight e^{−Δ/2} of 1.5·10⁻⁸, but the covariance's
        tempered weight e^{−Δ/8} is 1 %: in harsh water with random tag intervals the right
        alternative, dropped at 16, left the mixture's covariance collapsed onto a wrong
        solution, 2.0 % of valid estimates outside 3σ against 1.3 %). Only those within 16
        hold a new track's confirmation (docs/window-estimator.md, "Estimate").
    hypothesis_separation_m : float
        An alternative whose newest position is within this of a better one is the same
        solution (not kept), m, > 0.
    recheck_pings : int
        When an arrival of the newest ``recheck_pings`` pings is flagged, the window is also
        solved from other starts (docs/window-estimator.md), a turn being tried at each of those pings
        with a fix, ≥ 1 (default 8: all but the two oldest pings of the default window, the
        setting its numbers were measured with).
    tag_id : int or None
        Tag to track; None tracks the first tag heard.
    burst_interval_s : float or None
        The tag's nominal interval between pings, s, > 0, for a tag with a *stable* burst
        interval (the pings leave every T seconds, as the simulator's tag does): the emission
        times are then tied from ping to ping (docs/window-estimator.md, "Burst interval"). None (the
        default): a tag with random intervals, the emission times free.
    burst_sigma_s : float
        σ of one interval about the tag's period, s, > 0 (its jitter and its clock's wander
        over an interval), for ``burst_interval_s``. The period itself need not be known
        exactly: it only counts the whole intervals between two pings.
    """

    window_pings: int = 10
    min_pings: int = 4
    process_noise_psd: float = 0.002
    motion_loss: str = "mixture"
    maneuver_huber: float = 2.0
    maneuver_psd: float = 0.05
    maneuver_probability: float = 0.02
    initial_position_sigma_m: float = 50.0
    initial_velocity_sigma_mps: float = 0.5
    max_speed_mps: float = 2.0
    speed_limit_sigma_mps: float = 0.05
    max_position_sigma_m: float = 50.0
    confirm_sigma_m: float = 10.0
    max_late_fraction: float = 0.5
    restart_probability: float = 0.9999
    max_evaluations: int = 30
    variance_factor: bool = True
    hypotheses: int = 2
    hypothesis_cost_margin: float = 36.0
    hypothesis_separation_m: float = 3.0
    recheck_pings: int = 8
    tag_id: int | None = None
    burst_interval_s: float | None = None
    burst_sigma_s: float = 1e-4

    def __post_init__(self):
        set_tag_id(self)
        for name in ("process_noise_psd", "maneuver_huber", "maneuver_psd", "initial_position_sigma_m",
                     "initial_velocity_sigma_mps", "max_speed_mps", "speed_limit_sigma_mps", "max_position_sigma_m",
                     "confirm_sigma_m", "hypothesis_cost_margin", "hypothesis_separation_m", "burst_sigma_s"):
            set_number(self, name, 0, True)
        if self.burst_interval_s is not None:
            set_number(self, "burst_interval_s", 0, True)
        for name in ("restart_probability", "maneuver_probability"):
            set_number(self, name, 0, True, 1, True)
        set_number(self, "max_late_fraction", 0, True, 1)
        for name, low in (("window_pings", 3), ("min_pings", 2), ("max_evaluations", 5), ("recheck_pings", 1),
                          ("hypotheses", 0)):
            set_integer(self, name, low)
        if self.motion_loss not in MOTION_LOSSES:
            raise EstimationError(f"motion_loss must be one of {MOTION_LOSSES}, got {self.motion_loss!r}")
        if self.maneuver_psd <= self.process_noise_psd:
            raise EstimationError(f"maneuver_psd ({self.maneuver_psd}) must exceed process_noise_psd "
                                  f"({self.process_noise_psd})")
        if not isinstance(self.variance_factor, bool):
            raise EstimationError(f"variance_factor must be True or False, got {self.variance_factor!r}")
        if self.min_pings > self.window_pings:
            raise EstimationError(f"min_pings ({self.min_pings}) must not exceed window_pings ({self.window_pings})")


def range_sigma_m(channel: AssumedChannel) -> float:
    """σ of one arrival as a range, √((c σ_t)² + σ_p²), m, in the assumed ``channel``."""
    return math.hypot(channel.sound_speed_mps * channel.toa_sigma_s, channel.receiver_position_sigma_m)


def late_epsilon(channel: AssumedChannel) -> float:
    """ε of the late-only mixture (docs/window-estimator.md) in the assumed ``channel``:
    p √(2π) / ((1 − p) w), w = c W / σ with W the high end of its multipath delays."""
    p = channel.multipath_probability
    width = channel.sound_speed_mps * channel.multipath_delay_s[1] / range_sigma_m(channel)
    return p * math.sqrt(2.0 * math.pi) / ((1.0 - p) * width)


# --- the robust transforms: ψ with ψ² = ρ, and ψ' -------------------------------------------
def late_mixture(a: np.ndarray, epsilon: float) -> tuple[np.ndarray, np.ndarray]:
    """ψ_M(a) and ψ_M'(a) of the late-only mixture (docs/window-estimator.md), elementwise.

    Parameters
    ----------
    a : ndarray
        Standardised arrival residuals (positive: late).
    epsilon : float
        ε > 0 of the mixture.

    Returns
    -------
    (psi, dpsi) : ndarray, ndarray
        Same shape as ``a``; ψ² = ρ_M.
    """
    a = np.asarray(a, float)
    late = a > 0
    r = np.where(late, a, 0.0)
    g = np.exp(-0.5 * r * r)
    root = np.sqrt(np.maximum(2.0 * (math.log1p(epsilon) - np.log(g + epsilon)), 0.0))
    psi = np.where(late, root, a)
    # ψ' = ρ'/(2ψ) = r g / ((g + ε) ψ); its limit at 0⁺ is 1/√(1 + ε)
    tiny = root < 1e-6
    d = np.where(tiny, 1.0 / math.sqrt(1.0 + epsilon), r * g / ((g + epsilon) * np.where(tiny, 1.0, root)))
    return psi, np.where(late, d, 1.0)


def huber(u: np.ndarray, kappa: float) -> tuple[np.ndarray, np.ndarray]:
    """ψ_H(u) and ψ_H'(u) of Huber's loss ρ_H (u² for |u| ≤ κ, 2κ|u| − κ² beyond), elementwise."""
    u = np.asarray(u, float)
    big = np.abs(u) > kappa
    if not np.any(big):
        return u, np.ones_like(u)
    root = np.sqrt(np.where(big, 2.0 * kappa * np.abs(u) - kappa * kappa, 1.0))
    return np.where(big, np.sign(u) * root, u), np.where(big, kappa / root, 1.0)


def whitened_motion(dt_s: np.ndarray, process_noise_psd: float) -> tuple[np.ndarray, np.ndarray]:
    """L⁻¹ and L⁻¹F (each (n, 4, 4)) of the constant-velocity model over the steps ``dt_s`` (n,)
    (F, Q of :func:`~mpc_track.estimation.core.state.constant_velocity_model`, Q = L Lᵀ), in closed
    form: per axis Q₁ = q [[Δt³/3, Δt²/2], [Δt²/2, Δt]] has the Cholesky factor
    [[√(qΔt³/3), 0], [√(3qΔt)/2, √(qΔt)/2]]. The residual function
    (:mod:`~mpc_track.estimation.window.residuals`) computes the same rows from Δt itself; this
    is their numpy statement, the reference its tests hold it to."""
    dt = np.asarray(dt_s, float)[:, None]
    a = np.sqrt(process_noise_psd * dt**3 / 3.0)
    position, cross, velocity = 1.0 / a, -math.sqrt(3.0) / a, 2.0 / np.sqrt(process_noise_psd * dt)  # b/c = √3
    p, v = [0, 1], [2, 3]  # state (e, n, v_e, v_n): both axes' positions and velocities
    W, WF = np.zeros((2, len(dt), 4, 4))
    W[:, p, p] = WF[:, p, p] = position
    W[:, v, p] = WF[:, v, p] = cross
    W[:, v, v] = velocity
    WF[:, p, v] = position * dt  # WF = W F, F = [[I, Δt I], [0, I]]
    WF[:, v, v] = cross * dt + velocity
    return W, WF


def manoeuvre_mixture(u: np.ndarray, ratio: float, probability: float):
    """ψ, ∂ψ/∂u and the manoeuvre verdict of the two-q motion loss, per step.

    A step's whitened motion residual u (4,) (whitened with the quiet Q) is N(0, I) with
    probability 1 − p and N(0, λI) with probability p (λ = q_m/q: the same model with the
    manoeuvre's process noise). With s = |u|², A = (1 − p) e^{−s/2}, B = p λ⁻² e^{−s/(2λ)}::

        ρ(s) = −2 ln(A + B) + 2 ln(1 − p + p λ⁻²)     (ρ(0) = 0)
        ρ'(s) = (A + B/λ) / (A + B)                    (1 when quiet, 1/λ in a manoeuvre)

    and ψ(u) = g(s) u with g = √(ρ/s), so |ψ|² = ρ; ∂ψ/∂u = g I + 2 g'(s) u uᵀ,
    g' = (ρ' s − ρ) / (2 s² g).

    Parameters
    ----------
    u : ndarray (n, 4)
    ratio : float
        λ = q_m / q > 1.
    probability : float
        p in (0, 1).

    Returns
    -------
    psi : ndarray (n, 4)
    jacobian : ndarray (n, 4, 4)
    maneuvering : ndarray (n,) of bool
        Whether the manoeuvre component is the likelier (B > A).
    """
    u = np.asarray(u, float)
    lam, p = float(ratio), float(probability)
    s = np.sum(u * u, axis=1)
    log_a = math.log1p(-p) - 0.5 * s
    log_b = math.log(p) - 2.0 * math.log(lam) - 0.5 * s / lam
    lse = np.logaddexp(log_a, log_b)
    rho = np.maximum(-2.0 * lse + 2.0 * math.log((1.0 - p) + p / lam**2), 0.0)
    quiet = np.exp(log_a - lse)  # posterior probability of the quiet component
    d_rho = quiet + (1.0 - quiet) / lam
    tiny = s < 1e-12
    s_safe = np.where(tiny, 1.0, s)
    g = np.where(tiny, np.sqrt(d_rho), np.sqrt(rho / s_safe))
    g_safe = np.where(g > 0, g, 1.0)
    dg = np.where(tiny, 0.0, (d_rho * s_safe - rho) / (2.0 * s_safe**2 * g_safe))
    jac = g[:, None, None] * np.eye(4) + 2.0 * dg[:, None, None] * u[:, :, None] * u[:, None, :]
    return g[:, None] * u, jac, log_b > log_a


# --- one ping in the window --------------------------------------------------------------------
@dataclass(eq=False)
class _Kept:
    """A ping in the window: arrivals as ranges from its earliest one."""

    first_toa_s: float  # τ_k, s
    receivers: np.ndarray  # (m, 2) m
    ranges_m: np.ndarray  # (m,) c (toa − τ_k), m
    receiver_ids: np.ndarray  # (m,)
    h_m: float  # z_T − z_R, m
    ping: Ping
    fixes: tuple | None = None  # the fix candidates, computed when a cold solve needs them
    serial: int = -1  # the order in which the ping joined the window (window_states)
    block: np.ndarray | None = None  # (5, m) its arrivals as the residual function takes them

    def emission_s(self, e_m: float, c: float) -> float:
        return self.first_toa_s + e_m / c

    def arrivals(self) -> np.ndarray:
        """(5, m): ranges y m, mask 1, receiver east, north m, h² m² (pack_parameters)."""
        if self.block is None:
            m = len(self.ranges_m)
            self.block = np.vstack([self.ranges_m, np.ones(m), self.receivers.T, np.full(m, self.h_m**2)])
        return self.block


def _kept(ping: Ping, channel: AssumedChannel) -> _Kept:
    first = float(ping.toa_s.min())
    return _Kept(first, ping.receiver_positions, channel.sound_speed_mps * (ping.toa_s - first), ping.receiver_ids,
                 ping.depth_m - channel.receiver_depth_m, ping)


def _merge(old: _Kept, ping: Ping, channel: AssumedChannel) -> bool:
    """Add to ``old`` the arrivals of ``ping`` from receivers it lacks; whether any were added."""
    new = ~np.isin(ping.receiver_ids, old.receiver_ids)
    if not np.any(new):
        return False
    toa = np.concatenate([old.first_toa_s + old.ranges_m / channel.sound_speed_mps, ping.toa_s[new]])
    merged = Ping(np.vstack([old.receivers, ping.receiver_positions[new]]), toa,
                  np.concatenate([old.receiver_ids, ping.receiver_ids[new]]), ping.tag_id, old.ping.depth_m)
    fresh = _kept(merged, channel)
    old.first_toa_s, old.receivers, old.ranges_m = fresh.first_toa_s, fresh.receivers, fresh.ranges_m
    old.receiver_ids, old.ping, old.fixes, old.block = fresh.receiver_ids, merged, None, None
    return True


# --- the least-squares problem of one window -------------------------------------------------
def _whole_intervals(dtau: np.ndarray, period_s: float | None) -> tuple[np.ndarray, np.ndarray]:
    """The burst intervals between consecutive pings (docs/window-estimator.md, "Burst interval"):
    n_k = round(dτ_k / T) (K − 1,), at least 1, for the gaps ``dtau`` (K − 1,) s between their
    first arrivals, and (K − 2,) 1.0 where both steps of a pair are whole numbers of periods to
    within ``_INTERVAL_TOLERANCE_S`` (the pair has a row), else 0.0 — every pair when
    ``period_s`` is None (no interval known)."""
    if period_s is None or len(dtau) < 2:
        return np.ones(len(dtau)), np.zeros(max(len(dtau) - 1, 0))
    n = [round(gap / period_s) for gap in dtau.tolist()]  # floats: a window's few gaps
    whole = [k >= 1 and abs(gap - k * period_s) < _INTERVAL_TOLERANCE_S for k, gap in zip(n, dtau.tolist())]
    return np.maximum(n, 1.0), np.array([a and b for a, b in zip(whole[:-1], whole[1:])], dtype=float)


def _nearest_crossing(kept: _Kept, e_m: float, near: np.ndarray) -> np.ndarray | None:
    """Where the ping's first two receivers' range circles (ranges y − e, the tag h below)
    cross, the crossing nearest ``near`` (2,); where they miss, the point on their baseline
    where they come closest; None if a range is negative or the ping has one arrival."""
    if len(kept.receivers) < 2:
        return None
    s0, s1 = kept.receivers[0], kept.receivers[1]
    rho = kept.ranges_m[:2] - e_m
    if np.any(rho < 0):
        return None
    r0, r1 = np.sqrt(np.maximum(rho**2 - kept.h_m**2, 0.0))
    d = float(np.hypot(*(s1 - s0)))
    if d < 1e-6:
        return None
    u = (s1 - s0) / d
    a = (d * d + r0 * r0 - r1 * r1) / (2 * d)  # along the baseline from s0
    h2 = r0 * r0 - a * a
    if h2 <= 0:
        return s0 + u * float(np.clip(a, 0.0, d) if r0 + r1 < d else a)
    n = np.array([-u[1], u[0]])
    crossings = [s0 + u * a + n * math.sqrt(h2), s0 + u * a - n * math.sqrt(h2)]
    return min(crossings, key=lambda x: float(np.sum((x - near) ** 2)))


class _Problem:
    """The transformed residuals ψ(z) and their Jacobian for the pings ``kept`` (docs/window-estimator.md),
    evaluated by :mod:`~mpc_track.estimation.window.residuals` (one CasADi function per window
    shape gives both).

    Δt_k are fixed at construction (from the starting point ``z0``): the emission times move
    by the travel time of a few metres, which changes the motion model by nothing measurable.
    """

    def __init__(self, kept: list[_Kept], z0: np.ndarray, prior_mean: np.ndarray, prior_root: np.ndarray,
                 config: WindowConfig, channel: AssumedChannel, robust: bool = True, epsilon: float | None = None,
                 period_s: float | None = None):
        self.config = config
        self.robust = robust
        self.K = K = len(kept)
        self.n = _STATE * K
        c = channel.sound_speed_mps
        counts = [len(k.ranges_m) for k in kept]
        R = max(counts)
        # the function's arrivals are padded to R per ping; `slots` picks ours out of its rows
        if min(counts) == R:  # no padding (the usual case): one copy, ping after ping
            arrivals = np.concatenate([k.arrivals() for k in kept], axis=1)
        else:
            arrivals = np.zeros((5, K, R))
            arrivals[4] = 1.0
            for i, k in enumerate(kept):
                arrivals[:, i, :counts[i]] = k.arrivals()
            arrivals = arrivals.reshape(5, R * K)
        self.slots = slot = np.flatnonzero(arrivals[1])  # (n_a,) the kept arrivals' padded slots
        self.ping_of = slot // R  # (n_a,)
        self.n_a = n_a = len(slot)
        self.epsilon = late_epsilon(channel) if epsilon is None else epsilon
        tau = np.array([k.first_toa_s for k in kept])
        self.t_s = t = tau + z0[4::_STATE] / c
        self.prior_mean, self.prior_root = prior_mean, prior_root
        dtau = tau[1:] - tau[:-1]
        whole, paired = _whole_intervals(dtau, period_s)
        intervals = np.flatnonzero(paired)
        # row layout: arrivals, motion (4 per step), speed (1 per ping), burst intervals (1 per
        # pair of steps whose intervals are known), prior (4)
        self.row_motion = n_a
        self.row_speed = n_a + 4 * (K - 1)
        self.row_interval = self.row_speed + K
        self.row_prior = self.row_interval + len(intervals)
        self.m = self.row_prior + 4
        base = R * K + 4 * (K - 1) + K  # the function's first interval row
        rows = np.concatenate([slot, np.arange(R * K, base), base + intervals, base + max(K - 2, 0) + np.arange(4)])
        # in the order of the residual function's scalars (window_residuals._SCALARS)
        scalars = np.array([1.0 / range_sigma_m(channel), self.epsilon, float(robust),
                            config.maneuver_psd / config.process_noise_psd, config.maneuver_probability,
                            config.maneuver_huber, config.max_speed_mps, config.speed_limit_sigma_mps,
                            config.process_noise_psd, c, config.burst_sigma_s])
        self._evaluator = ResidualEvaluator(K, R, config.motion_loss, pack_parameters(
            K, R, arrivals, np.maximum(t[1:] - t[:-1], 1e-3), dtau, whole, paired, prior_mean, prior_root, scalars),
            rows)
        self._z = self._J = self._posterior = None

    def _evaluate(self, z: np.ndarray):
        """ψ, a and u at ``z`` (cached: MINPACK asks for the same point more than once)."""
        key = np.asarray(z, float).tobytes()  # a bytes compare: a tenth of np.array_equal's time
        if key == self._z:
            return
        if self._posterior is not None and self._posterior[0] == key:
            posterior = self._posterior[1]
            self._r, a, self.u = posterior.psi, posterior.a, posterior.u
        else:
            self._r, a, u = self._evaluator.evaluate(z)
            self.u = u.copy()
        self._r.flags.writeable = False
        self.a = a[self.slots]
        self._z, self._J = key, None

    def posterior(self, z: np.ndarray) -> Posterior:
        """What the estimate and the arrival cost need at ``z``
        (:func:`~mpc_track.estimation.window.residuals.posterior_function`; cached)."""
        key = np.asarray(z, float).tobytes()
        if self._posterior is None or self._posterior[0] != key:
            self._posterior = (key, self._evaluator.posterior(z))
        return self._posterior[1]

    def step(self, z: np.ndarray, damping: float, scale: np.ndarray) -> tuple[float, np.ndarray, float, np.ndarray]:
        """The compiled Levenberg–Marquardt step at ``z`` (:meth:`ResidualEvaluator.step`)."""
        return self._evaluator.step(z, damping, scale)

    def cost(self, z: np.ndarray) -> float:
        """Σψ² at ``z``, all rows, by the posterior's call: the last trial of a warm solve is
        its solution more often than not, where the estimate needs the posterior anyway."""
        return self.posterior(z).cost

    def newest_maneuvering(self) -> bool:
        """Whether the newest step (K ≥ 2) is likelier a manoeuvre than quiet at the last point
        evaluated (the two-q mixture's B > A, :func:`manoeuvre_mixture`), or beyond κ (Huber)."""
        cfg = self.config
        u = self.u[-1]
        if cfg.motion_loss == "huber":
            return bool(np.max(np.abs(u)) > cfg.maneuver_huber)
        ratio, p = cfg.maneuver_psd / cfg.process_noise_psd, cfg.maneuver_probability
        s = float(u @ u)
        return math.log(p) - 2.0 * math.log(ratio) - 0.5 * s / ratio > math.log1p(-p) - 0.5 * s

    def residuals(self, z: np.ndarray) -> np.ndarray:
        """ψ (m,) at ``z`` (read-only)."""
        self._evaluate(z)
        return self._r

    def jacobian(self, z: np.ndarray) -> np.ndarray:
        """∂ψ/∂z (m, n) at ``z`` (read-only)."""
        self._evaluate(z)
        if self._J is None:
            self._J = self._evaluator.jacobian(z)
            self._J.flags.writeable = False
        return self._J

    def information_factor(self, z: np.ndarray) -> SpdFactor | None:
        """The Cholesky factor of the Gauss–Newton information JᵀJ (ridge included) at ``z``, or
        None where it is singular."""
        J = self.jacobian(z)
        information = J.T @ J
        information.flat[::self.n + 1] += RIDGE
        return spd_factor(information)

    def log_information(self, z: np.ndarray) -> float:
        """ln det of the Gauss–Newton information JᵀJ (ridge included) at ``z``; inf where it is
        singular."""
        factor = self.information_factor(z)
        return math.inf if factor is None else log_det(factor)

    def data_cost(self, z: np.ndarray) -> float:
        """Σψ² without the arrival-cost rows."""
        r = self.residuals(z)
        return float(r[:self.row_prior] @ r[:self.row_prior])

    def flagged(self, z: np.ndarray) -> np.ndarray:
        """(n_a,) bool: arrivals more likely late than direct (π(a) < ½: exp(−a²/2) < ε)."""
        self._evaluate(z)
        return self.a > math.sqrt(2.0 * math.log(1.0 / self.epsilon))

    def arrival_cost(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """(μ, R, c) of the prior on state 1 once state 0 leaves (docs/window-estimator.md), from the rows
        that involve state 0, linearised at ``z``: the rows' cost is ≈ |R (x_1 − μ)|² + c,
        c their least cost (what the dropped ping adds to the track's total cost), R the
        upper-triangular root of the Schur complement Λ the posterior gives."""
        posterior = self.posterior(z)
        factor = spd_factor(posterior.arrival_information)
        if factor is None:  # cannot be with the ridge unless the Jacobian is not finite
            raise EstimationError("the arrival cost's information is not positive definite (a non-finite residual?)")
        mean = z[_STATE:_STATE + 4] + posterior.arrival_step
        return mean, (factor[0] * _LOWER).T, posterior.arrival_constant  # potrf leaves Λ's upper triangle


@dataclass
class _Solution:
    z: np.ndarray
    problem: _Problem
    converged: bool
    cost: float
    _log_information: tuple | None = field(default=None, repr=False)  # (z, value) (log_information)

    def log_information(self) -> float:
        """ln det of the Gauss–Newton information at ``z`` (``_Problem.log_information``; kept
        for this ``z``)."""
        if self._log_information is None or self._log_information[0] is not self.z:
            self._log_information = (self.z, self.problem.log_information(self.z))
        return self._log_information[1]


@dataclass
class _Hypothesis:
    """A solution of the window with its own arrival cost (μ, R) and ``offset``: the least cost
    of the pings it has dropped (``_Problem.arrival_cost``), so that solution.cost + offset is
    its whole track's cost and two hypotheses compare."""

    solution: _Solution
    prior_mean: np.ndarray
    prior_root: np.ndarray
    offset: float = 0.0

    @property
    def total(self) -> float:
        return self.solution.cost + self.offset

    @property
    def evidence(self) -> float:
        """−2 ln of the hypothesis's posterior mass in Laplace's approximation, up to a
        constant common to all: total + ln det JᵀJ (docs/window-estimator.md, "Hypotheses")."""
        return self.total + self.solution.log_information()


def _newest_position(z: np.ndarray) -> np.ndarray:
    return z[len(z) - _STATE:len(z) - _STATE + 2]


def mixture_moments(weights: np.ndarray, means: np.ndarray, covariances: np.ndarray,
                    spread_weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Mean (d,) and covariance (d, d) of a Gaussian mixture (moment matching).

    Parameters
    ----------
    weights : ndarray (n,)
        Non-negative component weights (normalised here).
    means : ndarray (n, d)
    covariances : ndarray (n, d, d)
    spread_weights : ndarray (n,), optional
        Weights v for the covariance (normalised here); default ``weights``.

    Returns
    -------
    (mean, covariance)
        μ = Σ w_i μ_i and P = Σ v_i (P_i + (μ_i − μ)(μ_i − μ)ᵀ): with v = w the moments of the
        mixture; with flatter v, a covariance about the same mean that gives the less likely
        components more room.
    """
    w = np.asarray(weights, float)
    w = w / w.sum()
    v = w if spread_weights is None else np.asarray(spread_weights, float) / np.sum(spread_weights)
    means = np.asarray(means, float)
    mean = w @ means
    d = means - mean
    P = np.einsum("i,ijk->jk", v, covariances) + np.einsum("i,ij,ik->jk", v, d, d)
    return mean, 0.5 * (P + P.T)


class WindowEstimator:
    """Sliding-window robust least-squares TDOA estimator (see the docs/window-estimator.md).

    Implements :class:`~mpc_track.estimation.core.estimate.TargetEstimator`, as
    :class:`~mpc_track.estimation.cascade.estimator.TdoaCascade` does.

    Parameters
    ----------
    config : WindowConfig or None
        The estimator's own settings (None: the defaults).
    channel : AssumedChannel or None
        What it assumes about the water (None: the defaults).

    Attributes
    ----------
    pings : int
        Pings used (≥ 2 receivers, or 1 as ``_fewest_arrivals`` allows, once the window has
        started).
    skipped : int
        Pings heard by one receiver (but with a stable burst interval once the track is
        confirmed), or before the first ping with a fix.
    stale : int
        Pings older than the window.
    merged : int
        Pings merged into one already in the window (its arrivals split over two calls).
    other_tags : int
        Detections of other tags.
    late : int
        Arrivals flagged late when their ping left the window (the final decision).
    reinit : int
        Restarts from a cold solve (docs/window-estimator.md).
    cold_solves : int
        Cold solves tried.
    not_converged : int
        Solves that stopped at the evaluation limit.
    no_fix : int
        Pings of ≥ 3 receivers without an admissible fix (only matters for a cold solve).
    switches : int
        Pings at which an alternative hypothesis became the chosen solution.
    """

    def __init__(self, config: WindowConfig | None = None, channel: AssumedChannel | None = None):
        config = WindowConfig() if config is None else config
        channel = AssumedChannel() if channel is None else channel
        if not isinstance(config, WindowConfig):
            raise EstimationError(f"config must be a WindowConfig, got {type(config).__name__}")
        if not isinstance(channel, AssumedChannel):
            raise EstimationError(f"channel must be an AssumedChannel, got {type(channel).__name__}")
        self.config, self.channel = config, channel
        self._range_sigma_m = range_sigma_m(channel)
        self._tag = config.tag_id
        self._kept: list[_Kept] = []
        self._solution: _Solution | None = None
        self._hypotheses: list[_Hypothesis] = []  # the alternatives, best first (docs/window-estimator.md)
        self._offset = 0.0  # the chosen solution's cost of the pings dropped (_Hypothesis.offset)
        self._confirmed = False  # a valid estimate since the start
        self._candidate: tuple[float, np.ndarray, np.ndarray] | None = None  # (_confirm)
        self._arrivals_left = 0  # arrivals of the pings that left the window
        self._epsilon = late_epsilon(channel)  # ε at the multipath probability seen (_adapted_epsilon)
        self._longest_late_s = 0.0  # the longest delay of the arrivals flagged late that left the window
        self._prior_mean = np.zeros(4)
        self._prior_root = np.zeros((4, 4))
        self._geometry: tuple[np.ndarray, float] | None = None
        self._consider = BiasConsider(channel.receiver_position_bias_sigma_m, channel.clock_offset_sigma_s,
                                      channel.sound_speed_mps)
        self._t_last_call = -math.inf
        for name in COUNTERS:
            setattr(self, name, 0)
        cfg = config
        self._restart_threshold = float(chi2.ppf(cfg.restart_probability, 4))
        # the loose start's model: every step as free as a manoeuvre
        self._loose = replace(cfg, process_noise_psd=cfg.maneuver_psd,
                              maneuver_psd=cfg.maneuver_psd * cfg.maneuver_psd / cfg.process_noise_psd)
        self._broad_root = np.diag([1 / cfg.initial_position_sigma_m] * 2 + [1 / cfg.initial_velocity_sigma_mps] * 2)

    @property
    def counters(self) -> dict[str, int]:
        """The counters as a dict (for the simulator's summary)."""
        return {n: int(getattr(self, n)) for n in COUNTERS}

    # --- public --------------------------------------------------------------------------------
    def update(self, t_s: float, detections: Sequence) -> Estimate:
        """Process the pings in ``detections`` and return the estimate at ``t_s``.

        Parameters
        ----------
        t_s : float
            Time of the estimate, s; not earlier than the previous call's.
        detections : sequence
            Objects with ``receiver_id``, ``toa_s`` (s), ``receiver_position`` ((2,) m),
            ``tag_id`` and ``depth_m`` (m), e.g. :class:`mpc_track.models.acoustics.Detection`.

        Returns
        -------
        Estimate
            The newest window state predicted to ``t_s`` (docs/window-estimator.md); ``info`` with
            ``stage`` ("none" before the first fix, "fix" while the window is shorter than
            ``min_pings``, "window"), ``pings``, ``detections``, ``gated_receivers`` (ids of the
            arrivals of this call's pings flagged late), ``late_in_window``, ``reinitialised``,
            ``maneuver`` (the newest step is likelier a manoeuvre), ``tentative`` (fewer
            than ``min_pings`` pings), ``misses`` (pings since the last one without a flagged
            arrival), ``crlb_m``, ``converged``, ``hypotheses`` (alternatives kept, whose
            mixture the estimate is) and ``counters``.
        """
        t = as_finite(t_s, "t_s (s)")
        if t < self._t_last_call:
            raise EstimationError(f"t_s went backwards: {t} after {self._t_last_call}")
        channel = self.channel
        pings, self._tag, count, other = pings_of_tag(detections, self._tag, channel.sound_speed_mps,
                                                      channel.timing_slack_s)
        self.other_tags += other
        new: list[_Kept] = []
        reinitialised = False
        for ping in pings:
            kept = self._add(ping)
            if kept is None:
                continue
            new.append(kept)
            reinitialised |= self._solve()
        self._t_last_call = t
        info = {"pings": len(new), "detections": count, "reinitialised": reinitialised, "gated_receivers": []}
        return self._estimate(t, new, info)

    # --- the window ----------------------------------------------------------------------------
    def _add(self, ping: Ping) -> _Kept | None:
        """Put ``ping`` into the window (dropping the oldest if full); the kept ping, or None
        if it was skipped, stale or merged."""
        cfg = self.config
        if len(ping.toa_s) < self._fewest_arrivals():
            self.skipped += 1
            return None
        kept = _kept(ping, self.channel)
        if self._solution is None:
            return self._start(kept)
        z = self._solution.z
        times = self._times(z)
        e_new, t_new = self._new_emission(kept, times, self._predict_position(times, z, kept.first_toa_s))
        near = np.flatnonzero(np.abs(times - t_new) < _MERGE_S)
        if near.size:  # the rest of a ping already kept (its arrivals split over two calls)
            if _merge(self._kept[near[0]], ping, self.channel):
                self.merged += 1
                return self._kept[near[0]]
            self.stale += 1
            return None
        if t_new < times[0]:
            self.stale += 1
            return None
        kept.serial = self.pings
        self.pings += 1
        if len(ping.toa_s) >= 3:
            self._geometry = (ping.receiver_positions, kept.h_m)
        slot = int(np.searchsorted(times, t_new))
        state = self._predicted_state(times, z, slot, t_new, e_new)
        full = len(self._kept) == cfg.window_pings
        self._carry(kept, slot, t_new, full)
        if full:
            self._drop_oldest()
            slot -= 1
            z = self._solution.z  # slot ≥ 1 before the drop: the ping is newer than the oldest
        self._kept.insert(slot, kept)
        self._solution.z = np.concatenate([z[:_STATE * slot], state, z[_STATE * slot:]])
        return kept

    def _fewest_arrivals(self) -> int:
        """The fewest arrivals of a ping the window takes: two; one with a stable burst
        interval once the track is confirmed (docs/window-estimator.md, "One arrival")."""
        return 1 if self.config.burst_interval_s is not None and self._confirmed else 2

    def _start(self, kept: _Kept) -> _Kept | None:
        """The first ping with a fix starts the window with the broad prior around it."""
        fix = self._fix(kept)
        if fix is None:
            self.skipped += 1
            return None
        kept.serial = self.pings
        self.pings += 1
        self._geometry = (kept.receivers, kept.h_m)
        e, _ = self._emission(kept, fix)
        self._kept = [kept]
        self._prior_mean = np.array([fix[0], fix[1], 0.0, 0.0])
        self._prior_root = self._broad_root
        z = np.array([fix[0], fix[1], 0.0, 0.0, e])
        self._solution = _Solution(z, None, True, 0.0)
        return kept

    def _drop_oldest(self) -> None:
        sol = self._solution
        problem = sol.problem  # the last solve's, on the pings still kept
        self._prior_mean, self._prior_root, constant = problem.arrival_cost(sol.z)
        self._offset += constant
        leaving = int(np.searchsorted(problem.ping_of, 1))  # ping 0's arrivals: the first rows
        late = problem.flagged(sol.z)[:leaving]
        if np.any(late):
            delays_s = problem.a[:leaving][late] * self._range_sigma_m / self.channel.sound_speed_mps
            self._longest_late_s = max(self._longest_late_s, float(delays_s.max()))
        self.late += int(np.count_nonzero(late))
        self._arrivals_left += leaving
        self._epsilon = self._adapted_epsilon()
        self._kept.pop(0)
        sol.z = sol.z[_STATE:]

    def _adapted_epsilon(self) -> float:
        """ε of the late-only mixture at the multipath probability and delays the run has
        shown: p the posterior mean under a Beta prior worth ``_PRIOR_ARRIVALS`` arrivals at
        the channel's ``multipath_probability``, given the arrivals flagged late of those that
        left the window — never below the assumed p (the clean path is unchanged) nor above
        ``_MAX_MULTIPATH``; the late component's width :meth:`_late_width_s`."""
        channel = self.channel
        p0 = channel.multipath_probability
        p = (self.late + p0 * _PRIOR_ARRIVALS) / (self._arrivals_left + _PRIOR_ARRIVALS)
        p = min(max(p, p0), _MAX_MULTIPATH)
        return (late_epsilon(channel) * (p / (1.0 - p)) / (p0 / (1.0 - p0)) * channel.multipath_delay_s[1]
                / self._late_width_s())

    def _late_width_s(self) -> float:
        """The width W of the late component, s, learned from the delays flagged late (module
        notes, "Late delays"): the posterior predictive of a uniform [0, W] under a Pareto
        prior (scale W_m, shape k = ``_DELAY_PRIOR_WEIGHT``) given n late delays, the
        longest d: 1/W_eff = (k + n) / ((k + n + 1) max(W_m, d)), W_m set so that W_eff
        is the channel's longest delay (``multipath_delay_s``' high end) before any."""
        k, n = _DELAY_PRIOR_WEIGHT, self.late
        scale_s = self.channel.multipath_delay_s[1] * k / (k + 1.0)
        return max(scale_s, self._longest_late_s) * (k + n + 1.0) / (k + n)

    def _carry(self, kept: _Kept, slot: int, t_new: float, drop: bool) -> None:
        """Give every hypothesis the new ping before the main window takes it (docs/window-estimator.md):
        its state predicted from the hypothesis's own predecessor, its emission from its own
        emissions and position (:meth:`_new_emission`), the oldest ping (when ``drop``) folded
        into the hypothesis's own arrival cost and its least cost into its offset. A
        hypothesis not solved on the current window is dropped.

        The emission is the hypothesis's own: the main track's, from a position tens of metres
        away, made every arrival of the ping look late, into the late tail where the cost is
        flat in the emission, and Gauss–Newton's step along it diverged."""
        carried = []
        for h in self._hypotheses:
            sol = h.solution
            if sol.problem is None or sol.problem.K != len(self._kept):
                continue
            z = sol.z
            times = self._times(z)
            state = self._predicted_state(times, z, slot, t_new, math.nan)
            state[4] = self._new_emission(kept, times, state[:2])[0]
            at = slot
            if drop:
                h.prior_mean, h.prior_root, constant = sol.problem.arrival_cost(z)
                h.offset += constant
                z, at = z[_STATE:], slot - 1
            sol.z = np.concatenate([z[:_STATE * at], state, z[_STATE * at:]])
            sol.problem = None  # solved again on the new window in _arbitrate
            carried.append(h)
        self._hypotheses = carried

    def _new_emission(self, kept: _Kept, times: np.ndarray, position: np.ndarray) -> tuple[float, float]:
        """(e_k m, t_k s) of a new ping for a track whose kept emissions are ``times`` (K,) and
        that puts the tag at ``position`` (2,): carried by the stable interval
        (:meth:`_tied_emission`), else from its earliest receiver's range (:meth:`_emission`)."""
        e, t = self._emission(kept, position)
        tied = self._tied_emission(times, t)
        return (e, t) if tied is None else (self.channel.sound_speed_mps * (tied - kept.first_toa_s), tied)

    def _tied_emission(self, times: np.ndarray, t_new: float) -> float | None:
        """With a stable burst interval, the emission time of a ping newer than the window
        (s): the newest kept emission ``times[-1]`` carried by whole mean intervals of the
        window, if that lies within ``_INTERVAL_TOLERANCE_S`` of ``t_new`` (its earliest
        arrival's) — else None. The earliest arrival may be late: a warm start that took it
        as direct made the ping's other arrivals look early, and three two-receiver pings
        whose nearer receiver was 20–30 ms late bent the track 30–46 m (the tests)."""
        period = self.config.burst_interval_s
        if period is None or len(times) < 2 or t_new <= times[-1]:
            return None
        span = times[-1] - times[0]
        n = round(span / period)
        if n < 1 or abs(span - n * period) > _INTERVAL_TOLERANCE_S:
            return None
        mean = span / n
        m = round((t_new - times[-1]) / mean)
        t = times[-1] + m * mean
        return t if m >= 1 and abs(t - t_new) < _INTERVAL_TOLERANCE_S else None

    def _times(self, z: np.ndarray) -> np.ndarray:
        """(K,) emission times of the kept pings, s, from the e_k of ``z``."""
        c = self.channel.sound_speed_mps
        return np.array([k.emission_s(z[_STATE * i + 4], c) for i, k in enumerate(self._kept)])

    def _emission(self, kept: _Kept, position: np.ndarray) -> tuple[float, float]:
        """(e_k m, t_k s) of a ping from a guess of the position: its earliest receiver's range."""
        first = int(kept.ranges_m.argmin())
        rho = math.hypot(*(position - kept.receivers[first]), kept.h_m)
        e = kept.ranges_m[first] - rho
        return e, kept.emission_s(e, self.channel.sound_speed_mps)

    def _predict_position(self, times: np.ndarray, z: np.ndarray, t_s: float) -> np.ndarray:
        Z = z.reshape(-1, _STATE)
        k = min(max(int(np.searchsorted(times, t_s)) - 1, 0), len(times) - 1)
        return Z[k, :2] + Z[k, 2:4] * (t_s - times[k])

    def _predicted_state(self, times, z, slot, t_new, e_new) -> np.ndarray:
        Z = z.reshape(-1, _STATE)
        k = max(slot - 1, 0)
        x = Z[k, :2] + Z[k, 2:4] * (t_new - times[k])
        return np.array([x[0], x[1], Z[k, 2], Z[k, 3], e_new])

    def _fix(self, kept: _Kept) -> np.ndarray | None:
        """The ping's fix (2,) — of two roots the one nearest its receivers' centroid — or None."""
        if kept.fixes is None:
            kept.fixes = ()
            s = kept.receivers
            if len(s) >= 3 and coincident_pair(s) is None and not collinear(s):
                ch = self.channel
                toa = kept.first_toa_s + kept.ranges_m / ch.sound_speed_mps
                try:
                    found = solve_fix(s, toa, kept.h_m, ch.sound_speed_mps, (ch.sound_speed_mps * ch.toa_sigma_s)**2,
                                      ch.receiver_position_sigma_m**2)
                except EstimationError:
                    found = ()
                kept.fixes = tuple(f.position for f in found
                                   if np.all(np.sqrt(np.sum((f.position - s) ** 2, axis=1) + kept.h_m**2)
                                             <= ch.max_range_m))
                self.no_fix += not kept.fixes
        if not kept.fixes:
            return None
        centroid = kept.receivers.mean(axis=0)
        return min(kept.fixes, key=lambda p: float(np.sum((p - centroid) ** 2)))

    # --- solving -------------------------------------------------------------------------------
    def _run(self, z0: np.ndarray, prior_mean: np.ndarray, prior_root: np.ndarray, robust: bool = True,
             epsilon: float | None = None, config: WindowConfig | None = None, warm: bool = False) -> _Solution:
        """Solve the window from ``z0``: ``warm`` (z0 the last solution with the new ping) by the
        compiled Levenberg–Marquardt loop, else by MINPACK's, whose trust region suits starts
        far from the solution (:mod:`~mpc_track.estimation.window.levenberg`'s notes)."""
        problem = _Problem(self._kept, z0, prior_mean, prior_root, config or self.config, self.channel, robust,
                           epsilon, self.config.burst_interval_s)
        if warm:
            result = levenberg_marquardt(problem.step, z0, self.config.max_evaluations, xtol=_XTOL, ftol=_FTOL,
                                         cost=problem.cost)
            z, converged = result.z, result.converged
        else:
            # leastsq: the same MINPACK lmder least_squares(method="lm") calls (the same scaling
            # by the Jacobian's columns), without its per-call wrappers. Without full_output,
            # which would also invert the normal matrix for a covariance we do not use; its
            # warning on a failure is the counter's to report.
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                z, status = leastsq(problem.residuals, z0, Dfun=problem.jacobian,
                                    maxfev=self.config.max_evaluations, xtol=_XTOL, ftol=_FTOL, gtol=1e-8)
            converged = status in (1, 2, 3, 4)
        self.not_converged += not converged
        fvec = problem.residuals(z)  # the solver's last evaluation, unless its last step was refused
        return _Solution(z, problem, converged, float(fvec @ fvec))

    def _solve(self) -> bool:
        """Re-solve the window (docs/window-estimator.md): search it from several starts (``_search``),
        then weigh the local minima found against the hypotheses carried from the last ping
        (``_arbitrate``). Whether the cold solution replaced the warm one."""
        minima: list[_Hypothesis] = []
        reinitialised = self._search(minima)
        self._arbitrate(minima, reinitialised)
        return reinitialised

    def _search(self, minima: list[_Hypothesis]) -> bool:
        """Solve the window warm; when an arrival of the newest pings is flagged, also from the
        plain least-squares solution (every arrival Gaussian) and other starts, keeping the
        lower robust cost; and cold when in doubt. The solutions not kept are appended to
        ``minima`` with their priors (after a restart: the other cold solutions). Whether the
        cold solution replaced the warm one."""
        ours = self._prior_mean, self._prior_root
        warm = self._run(self._solution.z, self._prior_mean, self._prior_root, epsilon=self._epsilon, warm=True)
        problem = warm.problem
        recent = problem.ping_of >= problem.K - self.config.recheck_pings
        newest = problem.ping_of == problem.K - 1
        if np.any(problem.flagged(warm.z)[recent]):
            plain = self._run(warm.z, self._prior_mean, self._prior_root, robust=False)
            tolerant = self._run(warm.z, self._prior_mean, self._prior_root, epsilon=_TOLERANT_EPSILON)
            loose = self._run(warm.z, self._prior_mean, self._prior_root, epsilon=self._epsilon, config=self._loose)
            starts = [plain.z, tolerant.z, loose.z] + self._manoeuvre_starts(warm.z) + self._segment_starts(warm.z)
            for z0 in starts:
                other = self._run(z0, self._prior_mean, self._prior_root, epsilon=self._epsilon)
                if other.cost < warm.cost:
                    warm, other = other, warm
                minima.append(_Hypothesis(other, *ours))
        self._solution = warm
        flagged = warm.problem.flagged(warm.z)
        doubt = bool(np.any(flagged[newest])) or not self._valid_window(warm, flagged)
        if not doubt or len(self._kept) < 2:
            return False
        colds = []
        for z_cold in self._cold_starts():
            self.cold_solves += 1
            cold = self._run(z_cold, self._prior_mean_cold(z_cold), self._broad_root, epsilon=self._epsilon)
            # the cold solution as a start of the warm problem (same objective: the lower cost wins)
            rewarmed = self._run(cold.z, *ours, epsilon=self._epsilon)
            if rewarmed.cost < warm.cost:
                warm, rewarmed = rewarmed, warm
            minima.append(_Hypothesis(rewarmed, *ours))
            if cold.converged:
                colds.append(_Hypothesis(cold, self._prior_mean_cold(z_cold), self._broad_root))
        self._solution = warm
        if not colds:
            return False
        colds.sort(key=lambda h: h.solution.cost)
        cold = colds[0].solution
        margin = warm.problem.data_cost(warm.z) - self._restart_threshold - cold.problem.data_cost(cold.z)
        if margin > 0:
            # the warm solution stays a rival, its whole-track cost above the cold one's by the
            # test's margin: should the restart be wrong, the pings that follow undo it
            rival = _Hypothesis(warm, *ours, offset=cold.cost + margin - warm.cost)
            minima[:] = colds[1:] + [rival]
            self._solution = cold
            self._prior_mean, self._prior_root = colds[0].prior_mean, colds[0].prior_root
            self.reinit += 1
            return True
        return False

    def _arbitrate(self, minima: list[_Hypothesis], reinitialised: bool) -> None:
        """Weigh the chosen solution, the other local minima of this ping's search (``minima``)
        and the hypotheses carried from the last ping (each solved once more, warm, on its own
        arrival cost) by their evidence (docs/window-estimator.md), one per basin (the cheapest of those
        whose newest positions are within ``hypothesis_separation_m``); keep the lowest as the
        solution and up to ``hypotheses`` others within ``hypothesis_cost_margin`` of it. A restart forgets
        the carried hypotheses (its test said their arrival costs contradict the data)."""
        cfg = self.config
        if reinitialised:
            self._offset, self._hypotheses = 0.0, []
        main = self._main()
        if cfg.hypotheses == 0:
            return
        # the minima share the chosen solution's objective (its offset); after a restart the
        # other cold solutions (offset 0) and the warm rival (its own offset)
        pool = [main] + [h if reinitialised else replace(h, offset=self._offset) for h in minima]
        for h in self._hypotheses:
            h.solution = self._run(h.solution.z, h.prior_mean, h.prior_root, epsilon=self._epsilon, warm=True)
            pool.append(h)
        # one per basin, its cheapest (the others are the same minimum less converged, whose
        # determinants differ by noise); then the basins by their evidence
        pool.sort(key=lambda h: h.total)
        basins: list[_Hypothesis] = []
        for h in pool:
            x = _newest_position(h.solution.z)
            if all(np.hypot(*(x - _newest_position(b.solution.z))) > cfg.hypothesis_separation_m for b in basins):
                basins.append(h)
        if len(basins) > 1:
            basins.sort(key=lambda h: h.evidence)
            least = basins[0].evidence
            basins = [h for h in basins if h.evidence <= least + cfg.hypothesis_cost_margin]
        chosen = basins[:cfg.hypotheses + 1]
        best = chosen[0]
        if best.solution is not main.solution:
            self.switches += 1
            self._solution, self._prior_mean, self._prior_root = best.solution, best.prior_mean, best.prior_root
            self._offset = best.offset
        self._hypotheses = chosen[1:]

    def _manoeuvre_starts(self, z: np.ndarray) -> list[np.ndarray]:
        """Starts in which the target turned or changed speed at one of the newest
        ``recheck_pings`` pings j rather than their arrivals being late: the states from j on
        lie on the straight line from state j − 1 through ping j's fix (each root), at the
        speed that takes it there (if plausible). The window then decides which costs less."""
        cfg = self.config
        Z = z.reshape(-1, _STATE)
        K = len(self._kept)
        times = np.array([k.emission_s(Z[i, 4], self.channel.sound_speed_mps) for i, k in enumerate(self._kept)])
        starts = []
        for j in range(max(1, K - cfg.recheck_pings), K):
            if self._fix(self._kept[j]) is None:
                continue
            for fix in self._kept[j].fixes:
                v = (fix - Z[j - 1, :2]) / max(times[j] - times[j - 1], 1e-3)
                if float(np.hypot(*v)) > cfg.max_speed_mps:
                    continue
                start = Z.copy()
                for i in range(j, K):
                    x = fix + v * (times[i] - times[j])
                    start[i] = [x[0], x[1], v[0], v[1], self._emission(self._kept[i], x)[0]]
                starts.append(start.ravel())
        return starts

    def _line(self, times, fixes) -> tuple[np.ndarray, np.ndarray, float] | None:
        """The Theil–Sen line (x0 (2,) m, v (2,) m/s, t0 s) through ``fixes`` at ``times``, its
        speed clipped to ``max_speed_mps``; None with < 2 fixes apart in time."""
        if len(fixes) < 2:
            return None
        t, p = np.array(times), np.array(fixes)
        i, j = np.triu_indices(len(t), 1)
        dt = t[j] - t[i]
        ok = dt > _MERGE_S
        if not np.any(ok):
            return None
        v = np.median((p[j] - p[i])[ok] / dt[ok, None], axis=0)
        speed = float(np.hypot(*v))
        if speed > self.config.max_speed_mps:
            v *= self.config.max_speed_mps / speed
        t0 = float(np.median(t))
        return np.median(p - v * (t - t0)[:, None], axis=0), v, t0

    def _segment_starts(self, z: np.ndarray) -> list[np.ndarray]:
        """Starts in which the target changed course (or stopped) at one of the newest
        ``recheck_pings`` pings j: the states before j as in ``z``, those from j on on the
        Theil–Sen line through the fixes of the pings from j on (≥ 2 of them) — a course
        change seen only by two-receiver pings at its onset, which a turn at one ping's fix
        (``_manoeuvre_starts``) cannot start."""
        Z = z.reshape(-1, _STATE)
        K = len(self._kept)
        times = self._times(z)
        fixes = [self._fix(k) for k in self._kept]
        starts, previous = [], None
        for j in range(max(1, K - self.config.recheck_pings), K - 1):
            ok = [i for i in range(j, K) if fixes[i] is not None]
            if ok == previous:
                continue  # the same line as the start at an earlier ping
            previous = ok
            line = self._line(times[ok], [fixes[i] for i in ok])
            if line is None:
                continue
            start = Z.copy()
            start[j:] = self._line_states(line, times)[j:]
            starts.append(start.ravel())
        return starts

    def _prior_mean_cold(self, z_cold: np.ndarray) -> np.ndarray:
        return z_cold[:4].copy()

    def _cold_starts(self) -> list[np.ndarray]:
        """The cold starts (docs/window-estimator.md): from the roots of the pings' fixes nearest their
        receivers' centroid, and, when some ping has two roots, from the others (the mirror
        track, which the first may hide at start-up)."""
        starts = [self._cold_start(self._fix)]
        if any(self._fix(k) is not None and len(k.fixes) > 1 for k in self._kept):
            starts.append(self._cold_start(self._other_fix))
        return [z for z in starts if z is not None] + self._sampled_lines() + self._tied_starts()

    def _tied_starts(self) -> list[np.ndarray]:
        """With a stable burst interval: for each root of each fix, that ping's emission time
        carried to every other ping by whole periods, so that a two-receiver ping's arrivals
        are two ranges and place it (the circles' crossing nearest the root); states on the
        Theil–Sen line through every ping so placed. Where most pings are heard by two
        receivers, the lines through the fixes alone rest on two or three of them."""
        cfg = self.config
        if cfg.burst_interval_s is None:
            return []
        c, T = self.channel.sound_speed_mps, cfg.burst_interval_s
        starts = []
        for ref in self._kept:
            if self._fix(ref) is None:
                continue
            for root in ref.fixes:
                t_ref = self._emission(ref, root)[1]
                times = np.array([t_ref + round((k.first_toa_s - t_ref) / T) * T for k in self._kept])
                placed = [(t, _nearest_crossing(k, c * (t - k.first_toa_s), root)) for t, k in zip(times, self._kept)]
                placed = [(t, x) for t, x in placed if x is not None]
                line = self._line([t for t, _ in placed], [x for _, x in placed])
                if line is not None:
                    starts.append(self._line_states(line, times).ravel())
        return starts

    def _sampled_lines(self, count: int = 2) -> list[np.ndarray]:
        """Cold starts on the ``count`` best of the lines through two fix roots of two pings
        (every root, every pair; speed ≤ ``max_speed_mps``), RANSAC-like: each line is scored,
        without solving, by the late-only arrival cost of every ping of the window at its
        point of the line (``_line_costs``). With many late arrivals the fixes of half the
        pings are wrong, and a Theil–Sen line through them all can miss the track."""
        cfg = self.config
        times = self._times(self._solution.z)
        roots = [(i, f) for i, k in enumerate(self._kept) if self._fix(k) is not None for f in k.fixes]
        if len(roots) < 2:
            return []
        ping = np.array([i for i, _ in roots])
        p = np.array([f for _, f in roots])
        a, b = np.triu_indices(len(roots), 1)
        a, b = a[ping[a] != ping[b]], b[ping[a] != ping[b]]
        v = (p[b] - p[a]) / np.maximum(times[ping[b]] - times[ping[a]], 1e-3)[:, None]
        ok = np.hypot(v[:, 0], v[:, 1]) <= cfg.max_speed_mps
        a, v = a[ok], v[ok]
        if not len(a):
            return []
        x = p[a][:, None, :] + v[:, None, :] * (times[None, :] - times[ping[a]][:, None])[..., None]  # (L, K, 2)
        order = np.argsort(self._line_costs(x))
        starts, chosen = [], []
        for line in order:
            if len(starts) == count:
                break
            if any(np.max(np.hypot(*(x[line] - x[c]).T)) < cfg.hypothesis_separation_m for c in chosen):
                continue
            chosen.append(line)
            state = [[*x[line, i], *v[line], self._emission(k, x[line, i])[0]] for i, k in enumerate(self._kept)]
            starts.append(np.array(state).ravel())
        return starts

    def _line_costs(self, x: np.ndarray) -> np.ndarray:
        """(L,) the late-only arrival cost of the window's pings at the positions ``x`` (L, K, 2)
        of L candidate tracks, each ping's e_k the best of its arrivals taken as direct."""
        total = np.zeros(len(x))
        for i, k in enumerate(self._kept):
            d = x[:, i, None, :] - k.receivers[None]  # (L, m, 2)
            lag = k.ranges_m - np.sqrt(np.sum(d * d, axis=2) + k.h_m**2)  # (L, m): e_k + the lateness
            a = (lag[:, None, :] - lag[:, :, None]) / self._range_sigma_m  # (L, reference, m)
            psi, _ = late_mixture(a, self._epsilon)
            total += np.min(np.sum(psi * psi, axis=2), axis=1)
        return total

    def _other_fix(self, kept: _Kept) -> np.ndarray | None:
        """The ping's fix root farthest from its receivers' centroid (the only one if one), or None."""
        if self._fix(kept) is None:
            return None
        centroid = kept.receivers.mean(axis=0)
        return max(kept.fixes, key=lambda p: float(np.sum((p - centroid) ** 2)))

    def _cold_start(self, pick) -> np.ndarray | None:
        """States from the pings' fixes (the root ``pick(kept)`` of each) and a Theil–Sen line
        through them; None with < 2 fixes."""
        times = self._times(self._solution.z)
        picked = [(t, f) for t, f in zip(times, map(pick, self._kept)) if f is not None]
        line = self._line([t for t, _ in picked], [f for _, f in picked])
        return None if line is None else self._line_states(line, times).ravel()

    def _line_states(self, line: tuple[np.ndarray, np.ndarray, float], times: np.ndarray) -> np.ndarray:
        """(K, 5): every kept ping's state on ``line`` (x0, v, t0 of ``_line``) at its time in
        ``times`` (K,), its e_k from that position."""
        x0, v, t0 = line
        states = np.empty((len(self._kept), _STATE))
        for i, k in enumerate(self._kept):
            x = x0 + v * (times[i] - t0)
            states[i] = [x[0], x[1], v[0], v[1], self._emission(k, x)[0]]
        return states

    def _valid_window(self, sol: _Solution, flagged: np.ndarray) -> bool:
        """Converged, long enough, and with at most ``max_late_fraction`` of its arrivals
        ``flagged`` (the solution's)."""
        return (sol.converged and len(self._kept) >= self.config.min_pings
                and np.count_nonzero(flagged) <= self.config.max_late_fraction * len(flagged))

    # --- output --------------------------------------------------------------------------------
    def _estimate(self, t_s: float, new: list[_Kept], info: dict) -> Estimate:
        cfg = self.config
        sol = self._solution
        info.update({"stage": "none", "tentative": True, "crlb_m": math.nan, "late_in_window": 0, "misses": 0,
                     "maneuver": False, "converged": False, "hypotheses": 0,
                     "counters": self.counters})
        if sol is None:
            nan2 = np.full(2, math.nan)
            return Estimate(t_s, nan2, nan2.copy(), np.diag(np.full(4, math.inf)), valid=False, info=info)
        problem = sol.problem
        flagged = problem.flagged(sol.z)
        P = self._newest_covariance(sol, flagged)
        x = sol.z[problem.n - _STATE:problem.n - 1].copy()
        t_last = float(problem.t_s[-1])
        late = int(np.count_nonzero(flagged))
        if late:
            newest_ids = {id(k) for k in new}
            gated = {int(k.receiver_ids[j]) for i, k in enumerate(self._kept) if id(k) in newest_ids
                     for j in np.flatnonzero(flagged[problem.ping_of == i])}
            info["gated_receivers"] = sorted(gated)
        info["late_in_window"] = late
        info["maneuver"] = problem.K > 1 and problem.newest_maneuvering()
        info["misses"] = self._misses(problem, flagged)
        info["converged"] = sol.converged
        info["hypotheses"] = len(self._hypotheses)
        if self._hypotheses:
            x, P = self._mixture(x, P)
        F, Q = constant_velocity_model(max(t_s - t_last, 0.0), cfg.process_noise_psd)
        x, P = F @ x, F @ P @ F.T + Q
        P = 0.5 * (P + P.T)
        if self._geometry is not None:
            s, h = self._geometry
            ch = self.channel
            info["crlb_m"] = float(np.sqrt(np.trace(single_ping_covariance(
                x[:2], s, h, (ch.sound_speed_mps * ch.toa_sigma_s) ** 2, ch.receiver_position_sigma_m**2))))
            P[:2, :2] += self._consider(x[:2], s, h)
        tentative = len(self._kept) < cfg.min_pings
        info["tentative"] = tentative
        info["stage"] = "fix" if tentative else "window"
        sigma = math.sqrt(max(float(P[0, 0] + P[1, 1]), 0.0))
        valid = (sol.problem is not None and self._valid_window(sol, flagged) and sigma <= cfg.max_position_sigma_m
                 and float(np.hypot(x[2], x[3])) <= cfg.max_speed_mps)
        if not self._confirmed:  # a new track (docs/window-estimator.md, "Estimate")
            ready = valid and sigma <= cfg.confirm_sigma_m and (not self._competing()
                                                                 or len(self._kept) == cfg.window_pings)
            valid = self._confirm(ready, t_s, x, P, bool(new))
        return Estimate(t_s, x[:2].copy(), x[2:].copy(), P, valid=bool(valid), info=info)

    def _competing(self) -> bool:
        """Whether a hypothesis's evidence is within ``_COMPETING_EXCESS`` of the solution's."""
        if not self._hypotheses:
            return False
        base = self._main().evidence
        return any(h.evidence - base <= _COMPETING_EXCESS for h in self._hypotheses)

    def _main(self) -> _Hypothesis:
        """The chosen solution as a hypothesis (its arrival cost and offset)."""
        return _Hypothesis(self._solution, self._prior_mean, self._prior_root, self._offset)

    def _confirm(self, ready: bool, t_s: float, x: np.ndarray, P: np.ndarray, fresh: bool) -> bool:
        """Whether a new track is confirmed now: this call brought a ping (``fresh``: a call
        without one re-reports the same solution, which cannot confirm itself), it is ``ready``
        (valid, √trace P ≤ ``confirm_sigma_m``, no competing hypothesis or a full window) and
        so was the last ping's solution, whose newest state (4,) carried to ``t_s`` agrees with
        ``x`` (4,) within ``_CONFIRM_GATE`` of the summed position covariances. A fresh call's
        solution becomes the candidate the next ping is held to."""
        if not fresh:
            return False
        agrees = False
        if ready and self._candidate is not None:
            t_last, x_last, P_last = self._candidate
            F, Q = constant_velocity_model(max(t_s - t_last, 0.0), self.config.process_noise_psd)
            offset = x[:2] - (F @ x_last)[:2]
            factor = spd_factor(P[:2, :2] + (F @ P_last @ F.T + Q)[:2, :2])
            agrees = factor is not None and float(offset @ spd_solve(factor, offset)) <= _CONFIRM_GATE
        self._candidate = (t_s, x.copy(), P.copy()) if ready else None
        self._confirmed = agrees
        return agrees

    def _mixture(self, x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The newest state (4,) and covariance (4, 4) of the mixture of the chosen solution
        (state ``x``, covariance ``P``) and the hypotheses (:func:`mixture_moments`): the mean
        weighted by e^{−Δ/2} (Δ: a hypothesis's evidence above the chosen one's), the
        covariance about it by e^{−Δ/(2T)}, T = ``_HYPOTHESIS_TEMPERATURE`` (docs/window-estimator.md, "The
        hypotheses' temperature"): a covariance that covers the competitive alternatives."""
        base = self._main().evidence
        excess, means, covariances = [0.0], [x], [P]
        for h in self._hypotheses:
            sol = h.solution
            flagged = sol.problem.flagged(sol.z)
            excess.append(max(h.evidence - base, 0.0))
            means.append(sol.z[sol.problem.n - _STATE:sol.problem.n - 1])
            covariances.append(self._newest_covariance(sol, flagged))
        if not np.all(np.isfinite(covariances)):
            return x, P
        excess = np.array(excess)
        return mixture_moments(np.exp(-0.5 * excess), np.array(means), np.array(covariances),
                               spread_weights=np.exp(-0.5 * excess / _HYPOTHESIS_TEMPERATURE))

    def _newest_covariance(self, sol: _Solution, flagged: np.ndarray) -> np.ndarray:
        """The covariance (4, 4) of the newest state (x, v): its block of the Gauss–Newton
        (JᵀJ)⁻¹ at the solution (robust weights included; the posterior's ``tail_covariance``),
        times, when configured, the larger of the window's variance factor (of the arrivals not
        ``flagged`` late) and the newest rows' own (``_local_variance_factor``); inf where JᵀJ
        is singular."""
        problem = sol.problem
        posterior = problem.posterior(sol.z)
        tail = posterior.tail_covariance
        if not np.isfinite(tail).all():
            return np.diag(np.full(4, math.inf))
        P = tail[-_STATE:-1, -_STATE:-1]
        if self.config.variance_factor:
            P = P * max(self._variance_factor(problem, sol.z, flagged),
                        self._local_variance_factor(problem, flagged, posterior))
        return P

    def _marginals(self, sol: _Solution, slots, flagged: np.ndarray) -> np.ndarray:
        """The covariances (len(slots), 4, 4) of the states (x, v) of the window's pings
        ``slots``: their blocks of the Gauss–Newton (JᵀJ)⁻¹ at the solution, times the window's
        variance factor when configured; inf where JᵀJ is singular."""
        problem = sol.problem
        factor = problem.information_factor(sol.z)
        if factor is None:
            return np.tile(np.diag(np.full(4, math.inf)), (len(slots), 1, 1))
        columns = np.zeros((problem.n, 4 * len(slots)))
        for i, k in enumerate(slots):
            columns[_STATE * k + np.arange(4), 4 * i + np.arange(4)] = 1.0
        inverse = spd_solve(factor, columns)
        blocks = np.array([inverse[_STATE * k + np.arange(4)][:, 4 * i:4 * i + 4] for i, k in enumerate(slots)])
        if self.config.variance_factor:
            blocks = blocks * self._variance_factor(problem, sol.z, flagged)
        return blocks

    def window_states(self) -> list[tuple[int, float, np.ndarray, np.ndarray]]:
        """Every ping of the window as the last solve sees it, oldest first: (serial, emission
        time s, state (4,) (e, n, v_e, v_n) m and m/s, covariance (4, 4)). ``serial`` numbers
        the pings in the order they joined the window (it does not change while a ping stays
        in it). A ping's state is smoothed by the pings after it in the window: the last one
        reported for a serial is a fixed-lag smoother's (lag up to ``window_pings`` − 1
        pings) — what :mod:`mpc_track.services.runs.reprocess` keeps. Empty before a solve."""
        sol = self._solution
        if sol is None or sol.problem is None or sol.problem.K != len(self._kept):
            return []
        Z = sol.z.reshape(-1, _STATE)
        covariances = self._marginals(sol, range(len(self._kept)), sol.problem.flagged(sol.z))
        return [(k.serial, float(t), Z[i, :4].copy(), covariances[i])
                for i, (k, t) in enumerate(zip(self._kept, sol.problem.t_s))]

    def _variance_factor(self, problem: _Problem, z: np.ndarray, flagged: np.ndarray) -> float:
        """max(1, σ̂₀²): the a-posteriori variance factor of the fit, Σψ² of the rows not flagged
        late over their redundancy (rows − unknowns), when it says the residuals are larger
        than the model's σ (a turn beyond q, biases) — the least-squares textbook's answer to a
        misspecified noise level, applied only to inflate."""
        r = problem.residuals(z)
        late = r[:problem.n_a][flagged]
        dof = len(r) - len(late) - problem.n
        if dof < 1:
            return 1.0
        return max(1.0, float(r @ r - late @ late) / dof)

    def _local_variance_factor(self, problem: _Problem, flagged: np.ndarray, posterior: Posterior) -> float:
        """σ̂² of the newest ping's rows — its arrivals not ``flagged`` late and its motion step —
        when significant, else 1: Σψ² of those rows over their redundancy Σ(1 − h_ii), h_ii the
        leverages (the diagonal of J (JᵀJ)⁻¹ Jᵀ, the ``posterior``'s), so that σ̂² ≈ 1 under the
        model; applied above ``_LOCAL_SIGNIFICANT``. The whole window's factor dilutes a burst's
        misfit over some 30 rows that fit; the newest state is the one it moves (erratic fish:
        1.4 → 0.8 % of valid estimates outside 3σ)."""
        K = problem.K
        if K < 2:
            return 1.0
        first = int(np.searchsorted(problem.ping_of, K - 1))  # the newest ping's arrivals: the last rows
        direct = ~flagged[first:]
        R = len(posterior.leverage) - 4
        arrivals = posterior.psi[first:problem.n_a][direct]
        motion = posterior.psi[problem.row_motion + 4 * (K - 2):problem.row_motion + 4 * (K - 1)]
        leverage = posterior.leverage[problem.slots[first:] - R * (K - 1)][direct].sum() + posterior.leverage[R:].sum()
        redundancy = len(arrivals) + 4 - float(leverage)
        if redundancy < _LOCAL_MIN_REDUNDANCY:
            return 1.0
        local = float(arrivals @ arrivals + motion @ motion) / redundancy
        return local if local > _LOCAL_SIGNIFICANT else 1.0

    def _misses(self, problem: _Problem, flagged: np.ndarray) -> int:
        """Consecutive newest pings with a flagged arrival."""
        if not flagged.any():  # the usual ping
            return 0
        late = np.zeros(problem.K, bool)
        late[problem.ping_of[flagged]] = True
        clean = np.flatnonzero(~late)
        return int(problem.K - 1 - clean[-1]) if clean.size else problem.K
