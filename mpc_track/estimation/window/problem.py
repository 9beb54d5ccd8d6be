"""The least-squares problem of one window: its pings, its rows, its solve.

Unknowns per kept ping k (oldest first): position x_k (2,) m, velocity v_k (2,) m/s and the
emission time as a range e_k = c (t_k − τ_k) m, τ_k the ping's earliest arrival; z = (x_0, v_0,
e_0, …) (5K,). The rows, each N(0, 1) under the model and through its loss
(:mod:`~mpc_track.estimation.window.losses`): every arrival, the motion of every step, a speed
limit per ping, with a stable burst interval the interval of every pair of steps that are whole
periods (:func:`whole_intervals`; with a known interval sequence, every pair once the pings are
placed in it: :mod:`~mpc_track.estimation.window.schedule`), with a random-interval tag's range a
box on each step's emission interval (:func:`random_interval_box`), and the arrival cost (μ, R)
of the oldest state: what the pings already dropped said of it, the Schur complement of the rows that involve it
(:meth:`Problem.arrival_cost`). :class:`Problem` evaluates them, with their Jacobian, through
the compiled functions of :mod:`~mpc_track.estimation.window.residuals`; :func:`solve_window`
solves it warm by the compiled Levenberg–Marquardt loop or from a far start by MINPACK.
docs/window-estimator.md: "Unknowns", "Residuals", "Burst interval", "Random intervals", "Each ping".
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from mpc_track.errors import EstimationError
from mpc_track.estimation.core.channel import AssumedChannel
from mpc_track.estimation.core.grouping import Ping
from mpc_track.estimation.core.spd import SpdFactor, log_det, spd_factor
from mpc_track.estimation.window.config import WindowConfig
from mpc_track.estimation.window.levenberg import levenberg_marquardt
from mpc_track.estimation.window.losses import late_epsilon, range_sigma_m
from mpc_track.estimation.window.residuals import RIDGE, Posterior, ResidualEvaluator, pack_parameters
from mpc_track.estimation.window.schedule import sequence_intervals

__all__ = ["INTERVAL_TOLERANCE_S", "MERGE_S", "STATE", "Kept", "Problem", "Solution", "kept_ping", "merge_ping",
           "random_interval_box", "solve_window", "valid_fit", "valid_window", "whole_intervals"]

STATE = 5  # unknowns per ping: x (2), v (2), e (1)
MERGE_S = 1.0  # two pings of one tag whose emissions are closer than this are one ping (pings are ~8 s apart)
# two pings' first arrivals are spaced as their emissions to within this (their receivers'
# travel times differ by less with receivers within ~700 m); a farther gap breaks the interval
INTERVAL_TOLERANCE_S = 0.5
LOWER = np.tri(4)  # the lower triangle of a (4, 4) factor
XTOL = FTOL = 1e-4  # the solvers' tolerances on the scaled step and on the relative reduction of the cost


@dataclass(eq=False)
class Kept:
    """A ping in the window: arrivals as ranges from its earliest one."""

    first_toa_s: float  # τ_k, s
    receivers: np.ndarray  # (m, 2) m
    ranges_m: np.ndarray  # (m,) c (toa − τ_k), m
    receiver_ids: np.ndarray  # (m,)
    h_m: float  # z_T − z_R, m
    ping: Ping
    fixes: tuple[np.ndarray, ...] | None = None  # the fix roots (2,), computed when a cold solve needs them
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


def kept_ping(ping: Ping, channel: AssumedChannel) -> Kept:
    """``ping`` as the window keeps it: its arrivals as ranges c (toa − τ) from its earliest, τ,
    and the tag's depth below the receivers."""
    first = float(ping.toa_s.min())
    return Kept(first, ping.receiver_positions, channel.sound_speed_mps * (ping.toa_s - first), ping.receiver_ids,
                 ping.depth_m - channel.receiver_depth_m, ping)


def merge_ping(old: Kept, ping: Ping, channel: AssumedChannel) -> bool:
    """Add to ``old`` the arrivals of ``ping`` from receivers it lacks; whether any were added."""
    new = ~np.isin(ping.receiver_ids, old.receiver_ids)
    if not np.any(new):
        return False
    toa = np.concatenate([old.first_toa_s + old.ranges_m / channel.sound_speed_mps, ping.toa_s[new]])
    merged = Ping(np.vstack([old.receivers, ping.receiver_positions[new]]), toa,
                  np.concatenate([old.receiver_ids, ping.receiver_ids[new]]), ping.tag_id, old.ping.depth_m)
    fresh = kept_ping(merged, channel)
    old.first_toa_s, old.receivers, old.ranges_m = fresh.first_toa_s, fresh.receivers, fresh.ranges_m
    old.receiver_ids, old.ping, old.fixes, old.block = fresh.receiver_ids, merged, None, None
    return True


def whole_intervals(dtau: np.ndarray, period_s: float | None) -> tuple[np.ndarray, np.ndarray]:
    """The burst intervals between consecutive pings (docs/window-estimator.md, "Burst interval"):
    n_k = round(dτ_k / T) (K − 1,), at least 1, for the gaps ``dtau`` (K − 1,) s between their
    first arrivals, and (K − 2,) 1.0 where both steps of a pair are whole numbers of periods to
    within ``INTERVAL_TOLERANCE_S`` (the pair has a row), else 0.0 — every pair when
    ``period_s`` is None (no interval known)."""
    if period_s is None or len(dtau) < 2:
        return np.ones(len(dtau)), np.zeros(max(len(dtau) - 1, 0))
    n = [round(gap / period_s) for gap in dtau.tolist()]  # floats: a window's few gaps
    whole = [k >= 1 and abs(gap - k * period_s) < INTERVAL_TOLERANCE_S for k, gap in zip(n, dtau.tolist())]
    return np.maximum(n, 1.0), np.array([a and b for a, b in zip(whole[:-1], whole[1:])], dtype=float)


def random_interval_box(dtau: np.ndarray, interval_range_s: tuple[float, float] | None) -> np.ndarray:
    """The random intervals' box per step (docs/window-estimator.md, "Random intervals"): (3,
    K − 1) rows n T_min, n T_max (s) and 1.0 where the step has a row, for the gaps ``dtau``
    (K − 1,) s between the pings' first arrivals and the tag's range (T_min, T_max) s. n is the
    number of intervals the step spans: the one n ≥ 1 whose [n T_min, n T_max] holds the gap to
    within ``INTERVAL_TOLERANCE_S`` (the first arrivals' travel times differ by less); a gap
    that several n or none fit (a ping missed by every receiver where the range is wide,
    another tag's ping) has no row. All zeros without a range."""
    box = np.zeros((3, len(dtau)))
    if interval_range_s is None:
        return box
    low, high = interval_range_s
    for k, gap in enumerate(dtau.tolist()):
        first = max(1, math.ceil((gap - INTERVAL_TOLERANCE_S) / high))  # the fewest intervals that reach it
        tol = INTERVAL_TOLERANCE_S
        fits = [n for n in (first, first + 1) if n * low - tol <= gap <= n * high + tol]
        if len(fits) == 1:
            box[:, k] = fits[0] * low, fits[0] * high, 1.0
    return box


class Problem:
    """The transformed residuals ψ(z) and their Jacobian for the pings ``kept``
    (docs/window-estimator.md), evaluated by :mod:`~mpc_track.estimation.window.residuals` (one
    CasADi function per window shape gives both).

    Δt_k are fixed at construction (from the starting point ``z0``): the emission times move
    by the travel time of a few metres, which changes the motion model by nothing measurable.
    """

    # at the last point evaluated (_evaluate): ψ (m,), a (n_a,) and u (K − 1, 4)
    _r: np.ndarray
    a: np.ndarray
    u: np.ndarray

    def __init__(self, kept: list[Kept], z0: np.ndarray, prior_mean: np.ndarray, prior_root: np.ndarray,
                 config: WindowConfig, channel: AssumedChannel, robust: bool = True, epsilon: float | None = None,
                 period_s: float | tuple[float, ...] | None = None):
        self.config = config
        self.robust = robust
        self.K = K = len(kept)
        self.n = STATE * K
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
        self.t_s = t = tau + z0[4::STATE] / c
        self.prior_mean, self.prior_root = prior_mean, prior_root
        dtau = tau[1:] - tau[:-1]
        # a known interval sequence (schedule.py) or a stable interval ties the emissions
        whole, paired = (sequence_intervals(tau, period_s) if isinstance(period_s, tuple)
                         else whole_intervals(dtau, period_s))
        intervals = np.flatnonzero(paired)
        box = random_interval_box(dtau, config.interval_range_s)
        boxed = np.flatnonzero(box[2])
        # row layout: arrivals, motion (4 per step), speed (1 per ping), burst intervals (1 per
        # pair of steps whose intervals are known), random intervals (1 per step with a box), prior (4)
        self.row_motion = n_a
        self.row_speed = n_a + 4 * (K - 1)
        self.row_interval = self.row_speed + K
        self.row_range = self.row_interval + len(intervals)
        self.row_prior = self.row_range + len(boxed)
        self.m = self.row_prior + 4
        base = R * K + 4 * (K - 1) + K  # the function's first interval row
        ranged = base + max(K - 2, 0)  # its first random-interval row
        rows = np.concatenate([slot, np.arange(R * K, base), base + intervals, ranged + boxed,
                               ranged + K - 1 + np.arange(4)])
        # in the order of the residual function's scalars (residuals._SCALARS)
        scalars = np.array([1.0 / range_sigma_m(channel), self.epsilon, float(robust),
                            config.maneuver_psd / config.process_noise_psd, config.maneuver_probability,
                            config.maneuver_huber, config.max_speed_mps, config.speed_limit_sigma_mps,
                            config.process_noise_psd, c, config.burst_sigma_s, config.interval_edge_sigma_s])
        self._evaluator = ResidualEvaluator(K, R, config.motion_loss, pack_parameters(
            K, R, arrivals, np.maximum(t[1:] - t[:-1], 1e-3), dtau, whole, paired, prior_mean, prior_root, scalars,
            box), rows)
        self._z: bytes | None = None  # the last point evaluated, as bytes (_evaluate)
        self._J: np.ndarray | None = None  # the Jacobian there, once asked for
        self._posterior: tuple[bytes, Posterior] | None = None  # (point, its posterior), the last asked for

    def _evaluate(self, z: np.ndarray) -> None:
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
        """(μ, R, c) of the prior on state 1 once state 0 leaves (docs/window-estimator.md, "Each
        ping"), from the rows
        that involve state 0, linearised at ``z``: the rows' cost is ≈ |R (x_1 − μ)|² + c,
        c their least cost (what the dropped ping adds to the track's total cost), R the
        upper-triangular root of the Schur complement Λ the posterior gives."""
        posterior = self.posterior(z)
        factor = spd_factor(posterior.arrival_information)
        if factor is None:  # cannot be with the ridge unless the Jacobian is not finite
            raise EstimationError("the arrival cost's information is not positive definite (a non-finite residual?)")
        mean = z[STATE:STATE + 4] + posterior.arrival_step
        return mean, (factor[0] * LOWER).T, posterior.arrival_constant  # potrf leaves Λ's upper triangle

    def misses(self, flagged: np.ndarray) -> int:
        """Consecutive newest pings with an arrival ``flagged`` (n_a,) late."""
        if not flagged.any():  # the usual ping
            return 0
        late = np.zeros(self.K, bool)
        late[self.ping_of[flagged]] = True
        clean = np.flatnonzero(~late)
        return int(self.K - 1 - clean[-1]) if clean.size else self.K


@dataclass
class Solution:
    """A solve of the window: its point ``z`` (5K,), the ``problem`` solved (None for the first
    ping's, before any solve, and for a carried hypothesis's until it is solved on the new
    window: :func:`~mpc_track.estimation.window.hypotheses.carry_hypotheses`), whether it
    ``converged`` and its ``cost`` Σψ² at ``z``."""

    z: np.ndarray
    problem: Problem | None
    converged: bool
    cost: float
    _log_information: tuple[np.ndarray, float] | None = field(default=None, repr=False)  # (z, value)

    @property
    def solved(self) -> Problem:
        """``problem``, of a solution that has been solved (:func:`solve_window`'s, as every one
        is but in the two cases its docstring names)."""
        assert self.problem is not None, "the window's solution has not been solved"
        return self.problem

    def log_information(self) -> float:
        """ln det of the Gauss–Newton information at ``z`` (:meth:`Problem.log_information`; kept
        for this ``z``)."""
        if self._log_information is None or self._log_information[0] is not self.z:
            self._log_information = (self.z, self.solved.log_information(self.z))
        return self._log_information[1]


def solve_window(kept: list[Kept], z0: np.ndarray, prior_mean: np.ndarray, prior_root: np.ndarray,
                 config: WindowConfig, channel: AssumedChannel, robust: bool = True, epsilon: float | None = None,
                 warm: bool = False) -> Solution:
    """Solve the window of the pings ``kept`` from ``z0`` under the arrival cost (``prior_mean``
    (4,), ``prior_root`` (4, 4)), the model of ``config`` (its motion, its evaluation limit,
    its burst interval) and ``channel`` (``robust``: the arrivals through the late-only
    mixture of ``epsilon``, by default the channel's, else Gaussian): ``warm`` (z0 the last
    solution with the new ping) by the compiled Levenberg–Marquardt loop, else by MINPACK's,
    whose trust region suits starts far from the solution
    (:mod:`~mpc_track.estimation.window.levenberg`'s notes)."""
    problem = Problem(kept, z0, prior_mean, prior_root, config, channel, robust, epsilon, config.tag_schedule)
    if warm:
        result = levenberg_marquardt(problem.step, z0, config.max_evaluations, xtol=XTOL, ftol=FTOL,
                                     cost=problem.cost)
        z, converged = result.z, result.converged
    else:
        from scipy.optimize import leastsq  # on first use: 0.2 s of import a run may never need
        # leastsq: the same MINPACK lmder least_squares(method="lm") calls (the same scaling
        # by the Jacobian's columns), without its per-call wrappers. Without full_output,
        # which would also invert the normal matrix for a covariance we do not use; its
        # warning on a failure is the counter's to report.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            z, status = leastsq(problem.residuals, z0, Dfun=problem.jacobian,
                                maxfev=config.max_evaluations, xtol=XTOL, ftol=FTOL, gtol=1e-8)
        converged = status in (1, 2, 3, 4)
    fvec = problem.residuals(z)  # the solver's last evaluation, unless its last step was refused
    return Solution(z, problem, converged, float(fvec @ fvec))


def valid_fit(sol: Solution, flagged: np.ndarray, config: WindowConfig) -> bool:
    """Whether the solution ``sol`` converged with at most ``max_late_fraction`` of its arrivals
    ``flagged`` (the solution's): :func:`valid_window` but the window's length."""
    return bool(sol.converged and np.count_nonzero(flagged) <= config.max_late_fraction * len(flagged))


def valid_window(sol: Solution, flagged: np.ndarray, pings: int, config: WindowConfig) -> bool:
    """Whether the solution ``sol`` of a window of ``pings`` pings may be reported: at least
    ``min_pings`` long and :func:`valid_fit`."""
    return pings >= config.min_pings and valid_fit(sol, flagged, config)
