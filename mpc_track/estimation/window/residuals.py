"""The window estimator's transformed residuals ψ(z) and their Jacobian, as one CasADi function.

:class:`~mpc_track.estimation.window.estimator.WindowEstimator` re-solves a small robust least-squares
problem at every ping (the rows of docs/window-estimator.md: arrivals through the late-only mixture,
motion steps through the two-q mixture or Huber's loss, a speed limit per ping, the arrival
cost). Levenberg–Marquardt asks for ψ and ∂ψ/∂z a handful of times per solve; written in numpy
each evaluation is some hundred array operations on arrays of a few dozen numbers, and their
per-call overhead, not arithmetic, was most of a ping's time. Here the same expressions are
built once per window shape as a CasADi SX function, differentiated by CasADi (no hand-written
Jacobian to keep in step with the residuals) and evaluated
through a :meth:`casadi.Function.buffer` (no conversions): one call gives ψ and the Jacobian's
structural nonzeros, which :class:`ResidualEvaluator` scatters into the rows the caller keeps
(some 350 of a 70 × 40 window's 2800 entries: writing the zeros too cost a third of the call).

Shapes. A window of K pings with at most R arrivals each is padded to R arrivals per ping; a
missing arrival has mask 0 and its rows are zero (the caller drops them). The function is
``f(z, p) -> (psi, jac, a, u)`` with z (5K,) as in docs/window-estimator.md, p the packed
parameters of :func:`pack_parameters`, psi (R K + 4 (K − 1) + K + (K − 2) + (K − 1) + 4,):
arrivals, motion, speed, burst interval, random interval and arrival-cost rows; jac the nonzeros of ∂ψ/∂z (same rows,
5K) in the order of its sparsity pattern (column-major), a (R K,) the standardised arrival
residuals and u (4 (K − 1),) the whitened motion residuals (row-major by step).

At a solution, :func:`posterior_function` gives in one call what the estimate and the next
ping's arrival cost need beside ψ: the newest states' block of (JᵀJ)⁻¹, the newest rows'
leverages and the Schur complement of the rows a dropped ping leaves, all from the sparse
JᵀJ and CasADi's LDLᵀ (in numpy: a dense 90 × 50 product, a Cholesky and a dozen small
solves, 0.2 ms a ping). A warm solve's last trial is evaluated by it (most often it is the
solution).

The numpy functions :func:`~mpc_track.estimation.window.losses.late_mixture`,
:func:`~mpc_track.estimation.window.losses.manoeuvre_mixture` and
:func:`~mpc_track.estimation.window.losses.huber` state the same transforms and are the reference the
tests hold these expressions to.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from mpc_track.estimation.window.levenberg import compiled_step

__all__ = ["RIDGE", "Posterior", "ResidualEvaluator", "function_builds", "pack_parameters", "posterior_function",
           "prebuild", "residual_function", "step_function"]

_STATE = 5
RIDGE = 1e-9  # added to the information before inverting: an arrival flagged late leaves e_k unseen
_LINEAR_BELOW = 1e-4  # ψ_M(a) = a/√(1 + ε) + O(a³) for 0 < a below this (the log form cancels there)
_SPEED_FLOOR = 1e-30  # |v| = √(v·v + this): differentiable at v = 0 (the start of every new ping's step)
# scalars at the end of p
_SCALARS = ("inv_sigma", "epsilon", "robust", "ratio", "probability", "kappa", "max_speed", "speed_sigma",
            "process_noise_psd", "sound_speed", "burst_sigma", "range_sigma")


def _sizes(K: int, R: int) -> dict[str, int]:
    return {"y": R * K, "mask": R * K, "sx": R * K, "sy": R * K, "h2": R * K, "dt": K - 1, "dtau": K - 1,
            "n": K - 1, "interval": max(K - 2, 0), "range_low": K - 1, "range_high": K - 1, "range_on": K - 1,
            "prior_mean": 4, "prior_root": 16, "scalars": len(_SCALARS)}


def _whitened_steps(x0, x1, dt, q):
    """L⁻¹(x₁ − F x₀) (4, K − 1) of the constant-velocity model, one column per step, for the
    states ``x0`` and ``x1`` (4, K − 1) at either end of each step and the steps ``dt`` (1, K − 1)
    (the rows of :func:`~mpc_track.estimation.window.losses.whitened_motion`, written out: per
    axis L⁻¹ = [[1/a, 0], [−√3/a, 2/√(qΔt)]], a = √(qΔt³/3))."""
    a = ca.sqrt(q * dt**3 / 3.0)
    position, cross, velocity = 1.0 / a, float(-np.sqrt(3.0)) / a, 2.0 / ca.sqrt(q * dt)
    moved = [x1[p, :] - x0[p, :] for p in (0, 1)]  # per axis; the state is (e, n, v_e, v_n)
    positions = [position * (moved[p] - dt * x0[p + 2, :]) for p in (0, 1)]
    velocities = [cross * moved[p] + velocity * x1[p + 2, :] - (cross * dt + velocity) * x0[p + 2, :]
                  for p in (0, 1)]
    return ca.vertcat(*positions, *velocities)


def _late_only(a, epsilon):
    """ψ_M(a) of the late-only mixture (docs/window-estimator.md), for SX ``a``."""
    r = ca.fmax(a, _LINEAR_BELOW)
    root = ca.sqrt(2.0 * (ca.log1p(epsilon) - ca.log(ca.exp(-0.5 * r * r) + epsilon)))
    late = ca.if_else(a > _LINEAR_BELOW, root, a / ca.sqrt(1.0 + epsilon))
    return ca.if_else(a > 0, late, a)


def _two_q(u, ratio, probability):
    """ψ(u) = g(|u|²) u of the two-q motion mixture (docs/window-estimator.md), for SX ``u``
    (4, K − 1), each column a step's."""
    s = ca.horzcat(*[ca.sumsqr(u[:, k]) for k in range(u.size2())])
    log_a = ca.log1p(-probability) - 0.5 * s
    log_b = ca.log(probability) - 2.0 * ca.log(ratio) - 0.5 * s / ratio
    lse = ca.fmax(log_a, log_b) + ca.log1p(ca.exp(-ca.fabs(log_a - log_b)))
    rho = ca.fmax(-2.0 * lse + 2.0 * ca.log((1.0 - probability) + probability / ratio**2), 0.0)
    quiet = ca.exp(log_a - lse)
    at_zero = ca.sqrt(quiet + (1.0 - quiet) / ratio)  # lim g as s → 0: √ρ'(0)
    g = ca.if_else(s < 1e-12, at_zero, ca.sqrt(ca.fmax(rho / ca.fmax(s, 1e-12), 1e-30)))
    return ca.repmat(g, u.size1(), 1) * u


def _huber(u, kappa):
    """ψ_H(u) of Huber's loss, elementwise, for SX ``u``."""
    big = ca.sign(u) * ca.sqrt(ca.fmax(2.0 * kappa * ca.fabs(u) - kappa * kappa, 1e-6 * kappa * kappa))
    return ca.if_else(ca.fabs(u) > kappa, big, u)


@lru_cache(maxsize=128)
def residual_function(K: int, R: int, motion_loss: str) -> ca.Function:
    """The CasADi function ``(z, p) -> (psi, jac, a, u)`` of a window of ``K`` pings padded to
    ``R`` arrivals each, with the motion loss ``motion_loss`` ("mixture" or "huber")."""
    if K < 1 or R < 1 or motion_loss not in ("mixture", "huber"):
        raise ValueError(f"no residual function for K={K}, R={R}, motion_loss={motion_loss!r}")
    sizes = _sizes(K, R)
    z = ca.SX.sym("z", _STATE * K)
    p = ca.SX.sym("p", sum(sizes.values()))
    part, at = {}, 0
    for name, size in sizes.items():
        part[name], at = p[at:at + size], at + size
    inv_sigma, epsilon, robust, ratio, probability, kappa, max_speed, speed_sigma, q, c, burst_sigma, range_sigma = (
        part["scalars"][i] for i in range(len(_SCALARS)))
    Z = ca.reshape(z, _STATE, K)  # column k: (x, y, v_x, v_y, e) of ping k
    # The graph is built a row of pings (or of steps) at a time: the same scalar expressions as
    # one at a time (the same numbers, bit for bit), in a tenth of the Python calls, and with few
    # repeated subexpressions, so CasADi's pass merging them ("cse") is left out: it was 70 % of
    # a build (0.27 s of K = 1…10 at R = 3) and saved 6 % of the instructions, no measurable time.
    def per_arrival(i):  # (R K,): Z[i, k] in each of ping k's R arrival slots
        return ca.vec(ca.repmat(Z[i, :], R, 1))

    dx, dy = per_arrival(0) - part["sx"], per_arrival(1) - part["sy"]
    rho = ca.sqrt(dx * dx + dy * dy + part["h2"])
    a = (part["y"] - per_arrival(4) - rho) * inv_sigma
    psi_a = part["mask"] * ca.if_else(robust > 0.5, _late_only(a, epsilon), a)
    if K > 1:
        steps = _whitened_steps(Z[:4, :K - 1], Z[:4, 1:], part["dt"].T, q)  # (4, K − 1)
        u = ca.vec(steps)
        psi_u = _huber(u, kappa) if motion_loss == "huber" else ca.vec(_two_q(steps, ratio, probability))
    else:
        u = psi_u = ca.SX(0, 1)
    speed = ca.sqrt(Z[2, :] ** 2 + Z[3, :] ** 2 + _SPEED_FLOOR).T
    psi_v = ca.fmax(speed - max_speed, 0.0) / speed_sigma
    # the tag's stable burst interval (docs/window-estimator.md): the mean interval of a step less
    # that of the next, D_k = dτ_k + (e_{k+1} − e_k)/c over n_k whole intervals, in rows 0 where
    # the interval is not known
    if K > 2:
        per = 1.0 / part["n"]
        mean = (part["dtau"] + (Z[4, 1:].T - Z[4, :K - 1].T) / c) * per
        psi_i = part["interval"] * (mean[1:] - mean[:K - 2]) / (burst_sigma * ca.sqrt(per[:K - 2] + per[1:]))
    else:
        psi_i = ca.SX(0, 1)
    # random intervals (docs/window-estimator.md, "Random intervals"): each step's emission
    # interval d_k = dτ_k + (e_{k+1} − e_k)/c inside [low_k, high_k], a hinge on either side
    if K > 1:
        d = part["dtau"] + (Z[4, 1:].T - Z[4, :K - 1].T) / c
        outside = ca.fmax(part["range_low"] - d, 0.0) + ca.fmax(d - part["range_high"], 0.0)
        psi_r = part["range_on"] * outside / range_sigma
    else:
        psi_r = ca.SX(0, 1)
    psi_p = ca.reshape(part["prior_root"], 4, 4).T @ (Z[:4, 0] - part["prior_mean"])
    psi = ca.vertcat(psi_a, psi_u, psi_v, psi_i, psi_r, psi_p)
    return ca.Function(f"window_residuals_{K}x{R}_{motion_loss}", [z, p], [psi, ca.jacobian(psi, z), a, u],
                       ["z", "p"], ["psi", "jac", "a", "u"])


@lru_cache(maxsize=128)
def step_function(K: int, R: int, motion_loss: str) -> ca.Function:
    """:func:`residual_function`'s Levenberg–Marquardt step
    (:func:`~mpc_track.estimation.window.levenberg.compiled_step`): ``(z, p, damping, scale) -> (psi,
    jac, a, u, cost, step, predicted, new_scale)``."""
    return compiled_step(residual_function(K, R, motion_loss))


@lru_cache(maxsize=128)
def posterior_function(K: int, R: int, motion_loss: str) -> ca.Function:
    """:func:`posterior`'s function of :func:`residual_function`."""
    return posterior(residual_function(K, R, motion_loss), K, R)


def function_builds() -> int:
    """How many of the window's CasADi functions this process has built (the misses of
    :func:`residual_function`'s, :func:`step_function`'s and :func:`posterior_function`'s caches):
    a counter that stays put while every window shape asked for is cached."""
    return sum(f.cache_info().misses for f in (residual_function, step_function, posterior_function))


def forget_functions() -> None:
    """Empty the function caches and this thread's evaluation buffers (which hold the functions
    too): the state of a process that has built none, for tests and measurements of cold starts."""
    for function in (residual_function, step_function, posterior_function):
        function.cache_clear()
    _buffers.cache = {}


def prebuild(max_pings: int, receivers: int, motion_loss: str) -> int:
    """Build now the functions of every window a track of ``receivers`` receivers grows
    through, K = 1 … ``max_pings`` pings padded to ``receivers`` arrivals (R is the most
    arrivals of a ping in the window: once a ping every receiver heard is in it, as in a
    formation the tag's pings reach whole). Each is milliseconds of CasADi work (K = 10: 13 ms
    at R = 3, 50 ms at R = 48) that would otherwise fall on the first ping of its K, in the
    tracker's step. Returns how many this
    call built (0: all were cached already)."""
    if max_pings < 1 or receivers < 1:
        raise ValueError(f"prebuild needs max_pings >= 1 and receivers >= 1, got {max_pings} and {receivers}")
    before = function_builds()
    for K in range(1, max_pings + 1):
        step_function(K, receivers, motion_loss)
        posterior_function(K, receivers, motion_loss)
    return function_builds() - before


def posterior(residuals: ca.Function, K: int, R: int) -> ca.Function:
    """What the window needs at a solution, beside the outputs of ``residuals`` (a
    :func:`residual_function` of ``K`` pings padded to ``R`` arrivals), in
    one call: ``(z, p) -> (psi, jac, a, u, tail_covariance, leverage, arrival_information,
    arrival_step, arrival_constant)``.

    With H = JᵀJ + ``RIDGE`` I, the Gauss–Newton information at z (the padding's rows are zero,
    so all the function's rows may enter):

    * ``tail_covariance`` (t, t), t = min(10, 5K): the trailing block of H⁻¹, the last two
      states' covariance (the newest ping's rows touch no other);
    * ``leverage`` (R + 4,) (R when K = 1): the leverages h_ii = J_i H⁻¹ J_iᵀ of the newest
      ping's R arrival rows and of the last motion step's 4 rows (their Jacobian's last t
      columns with ``tail_covariance``);
    * the arrival cost of state 1 once state 0 leaves, from the rows that involve state 0 (its
      arrivals, the first motion step, its speed row, the prior), linearised at z: with H₀ =
      J₀ᵀJ₀ + ``RIDGE`` I over state 0 and state 1's (x, v) (9 columns), g₀ = J₀ᵀψ₀ and
      δ = −H₀⁻¹g₀, ``arrival_information`` (4, 4) the Schur complement Λ = H_bb − H_ba H_aa⁻¹ H_ab
      (state 0 eliminated), ``arrival_step`` (4,) δ_b (state 1's minimiser less z) and
      ``arrival_constant`` the rows' least cost |ψ₀|² + g₀ᵀδ; zeros when K = 1.
    """
    n = _STATE * K
    z, p = ca.MX.sym("z", n), ca.MX.sym("p", residuals.size1_in(1))
    outputs = residuals(z, p)
    psi, jac = outputs[0], outputs[1]
    information = ca.mtimes(jac.T, jac) + RIDGE * ca.MX.eye(n)
    t = min(2 * _STATE, n)
    selector = ca.DM(ca.Sparsity.triplet(n, t, list(range(n - t, n)), list(range(t))), 1.0)
    tail_covariance = ca.solve(information, selector, "ldl")[n - t:, :]
    newest = list(range(R * (K - 1), R * K))
    if K > 1:
        newest += list(range(R * K + 4 * (K - 2), R * K + 4 * (K - 1)))
    rows = jac[newest, n - t:]
    leverage = ca.sum2(ca.mtimes(rows, tail_covariance) * rows)
    if K > 1:
        first = list(range(R)) + list(range(R * K, R * K + 4)) + [R * K + 4 * (K - 1)] + list(
            range(residuals.size1_out(0) - 4, residuals.size1_out(0)))
        J0, psi0 = jac[first, :_STATE + 4], psi[first]
        H0 = ca.mtimes(J0.T, J0) + RIDGE * ca.MX.eye(_STATE + 4)
        g0 = ca.mtimes(J0.T, psi0)
        H_aa, H_ab, H_bb = H0[:_STATE, :_STATE], H0[:_STATE, _STATE:], H0[_STATE:, _STATE:]
        arrival_information = H_bb - ca.mtimes(H_ab.T, ca.solve(H_aa, H_ab, "ldl"))
        delta = -ca.solve(H0, g0, "ldl")
        arrival_step, arrival_constant = delta[_STATE:], ca.sumsqr(psi0) + ca.dot(g0, delta)
    else:
        arrival_information, arrival_step, arrival_constant = ca.MX.zeros(4, 4), ca.MX.zeros(4), ca.MX(0.0)
    names = [residuals.name_out(i) for i in range(residuals.n_out())]
    return ca.Function(f"{residuals.name()}_posterior", [z, p],
                       [*outputs, tail_covariance, leverage, ca.densify(arrival_information),
                        ca.densify(arrival_step), arrival_constant],
                       ["z", "p"], [*names, "tail_covariance", "leverage", "arrival_information", "arrival_step",
                                    "arrival_constant"])


def pack_parameters(K: int, R: int, arrivals: np.ndarray, dt: np.ndarray, dtau: np.ndarray, n: np.ndarray,
                    interval: np.ndarray, prior_mean: np.ndarray, prior_root: np.ndarray,
                    scalars: np.ndarray, box: np.ndarray | None = None) -> np.ndarray:
    """The parameter vector p of :func:`residual_function`.

    ``arrivals`` (5, R K): per padded arrival slot (R per ping) its range y m, mask (1 where an
    arrival sits, else 0), receiver east and north m and squared depth difference h² m² (1
    where no arrival: keeps the dropped range finite); ``dt`` (K − 1,) s the steps of the motion
    model; ``dtau`` (K − 1,) s the gaps between the pings' first arrivals, ``n`` (K − 1,) the
    whole burst intervals in them (≥ 1) and ``interval`` (K − 2,) 1 where a pair of steps has a
    burst-interval row, else 0; ``prior_mean`` (4,) and ``prior_root`` (4, 4) the arrival cost;
    ``scalars`` (len(_SCALARS),) in the order of ``_SCALARS``; ``box`` (3, K − 1) the random
    intervals' bounds per step, s, and 1 where the step has that row, else 0 (None: no rows).
    """
    if box is None:
        box = np.zeros((3, K - 1))
    return np.concatenate([arrivals.ravel(), dt, dtau, n, interval, box.ravel(), prior_mean, prior_root.ravel(),
                           scalars])


@dataclass(frozen=True)
class Posterior:
    """:func:`posterior_function`'s results at a point, for the rows a problem keeps: ψ (rows,),
    a (arrivals,), u (K − 1, 4), the cost |ψ|², ``tail_covariance`` (t, t), ``leverage`` (R + 4,)
    (the newest ping's padded arrival slots, then the last motion step's rows) and the arrival
    cost's Λ (4, 4), step (4,) and constant."""

    psi: np.ndarray
    a: np.ndarray
    u: np.ndarray
    cost: float
    tail_covariance: np.ndarray
    leverage: np.ndarray
    arrival_information: np.ndarray
    arrival_step: np.ndarray
    arrival_constant: float


_buffers = threading.local()


def _bind(function: ca.Function, arguments, results):
    """``function``'s buffer and trigger with its arguments and results in the arrays given."""
    buffer, trigger = function.buffer()
    # casadi's stubs give set_arg and set_res a third argument, the buffer's size, which its SWIG
    # wrapper takes from the memoryview itself (and refuses when passed): a gap in the stubs
    for i, array in enumerate(arguments):
        buffer.set_arg(i, memoryview(array))  # type: ignore[call-arg]
    for i, array in enumerate(results):
        buffer.set_res(i, memoryview(array))  # type: ignore[call-arg]
    return buffer, trigger


_SCATTERS_KEPT = 64  # per window shape: the row patterns (paddings, interval rows) seen lately


class _ShapeBuffers:
    """One thread's CasADi buffers of one window shape: the residual function's, its
    Levenberg–Marquardt step's (:func:`~mpc_track.estimation.window.levenberg.compiled_step`) and its
    posterior's, which share their argument and result arrays (z, p, ψ, the Jacobian's nonzeros,
    a, u; then the step's damping, scale, cost, step, predicted reduction and new scale, and the
    posterior's own); the row and column of
    each nonzero; the evaluator whose parameters p holds and the point the results are at; and
    where the nonzeros go for each pattern of kept rows."""

    def __init__(self, K: int, R: int, motion_loss: str):
        function = residual_function(K, R, motion_loss)
        n = _STATE * K
        self.arrays = (np.zeros(n), np.zeros(function.size1_in(1)), np.zeros(function.size1_out(0)),
                       np.zeros(function.nnz_out(1)), np.zeros(R * K), np.zeros(4 * (K - 1)))
        self.step_arrays = (np.zeros(1), np.zeros(n), np.zeros(1), np.zeros(n), np.zeros(1), np.zeros(n))
        results = self.arrays[2:]
        post = posterior_function(K, R, motion_loss)
        self.posterior_arrays = tuple(np.zeros(post.nnz_out(i)) for i in range(len(results), post.n_out()))
        self.tail = post.size1_out(len(results))  # tail_covariance's side
        self.shape = (K, R)
        self._bind_all(function, step_function(K, R, motion_loss), post)
        self._columns = n
        self._pattern = tuple(np.array(i, dtype=np.intp) for i in function.sparsity_out(1).get_triplet())
        self.loaded = None
        self.at: bytes | None = None  # the point of the results (None: unknown)
        self._scatters: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def _bind_all(self, residuals: ca.Function, step: ca.Function, post: ca.Function) -> None:
        arguments, results = self.arrays[:2], self.arrays[2:]
        self._buffer, self.trigger = _bind(residuals, arguments, results)  # the buffers own the views
        self._step_buffer, self.step_trigger = _bind(step, arguments + self.step_arrays[:2],
                                                     results + self.step_arrays[2:])
        self._posterior_buffer, self.posterior_trigger = _bind(post, arguments, results + self.posterior_arrays)

    def scatter(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(source, target): the nonzeros in ``rows`` and their flat indices in the (len(rows),
        5K) Jacobian of those rows (cached: a window's shape has few paddings)."""
        key = rows.tobytes()
        scatter = self._scatters.get(key)
        if scatter is None:
            position = np.full(len(self.arrays[2]), -1, dtype=np.intp)
            position[rows] = np.arange(len(rows))
            pattern_rows, pattern_columns = self._pattern
            kept = position[pattern_rows]
            source = np.flatnonzero(kept >= 0)
            if len(self._scatters) >= _SCATTERS_KEPT:  # bounded for a service that runs for days
                self._scatters.clear()
            scatter = self._scatters[key] = (source, kept[source] * self._columns + pattern_columns[source])
        return scatter


class ResidualEvaluator:
    """ψ, ∂ψ/∂z, a and u of one window problem at a point, through a CasADi buffer.

    Parameters
    ----------
    K, R : int
        Pings in the window and arrivals per ping after padding.
    motion_loss : str
    parameters : ndarray
        p of :func:`pack_parameters`.
    rows : ndarray of int
        The function's rows to keep (the padding's are zero), in the order wanted.

    The buffers are per thread and per function (the service steps its tracker in a worker
    thread): a and u from :meth:`evaluate` are views of arrays shared by the problems of one
    thread, so read them before the next call, or copy them.
    """

    def __init__(self, K: int, R: int, motion_loss: str, parameters: np.ndarray, rows: np.ndarray):
        cache = getattr(_buffers, "cache", None)
        if cache is None:
            cache = _buffers.cache = {}
        key = (K, R, motion_loss)
        if key not in cache:
            cache[key] = _ShapeBuffers(K, R, motion_loss)
        self._shared = shared = cache[key]
        self._z, self._p, self._psi, self._nonzeros, self._a, self._u = shared.arrays
        self._parameters = np.ascontiguousarray(parameters, float)
        if self._parameters.shape != self._p.shape:
            raise ValueError(f"parameters have shape {self._parameters.shape}, the function takes {self._p.shape}")
        self._rows = np.asarray(rows, dtype=np.intp)
        self._shape = (len(self._rows), _STATE * K)
        self._source, self._target = shared.scatter(self._rows)

    def _load(self, z: np.ndarray) -> bool:
        """Put ``z`` and our parameters in the buffers; whether the results are already at z."""
        shared = self._shared
        if shared.loaded is not self:  # another problem of this shape was evaluated since
            self._p[:] = self._parameters
            shared.loaded, shared.at = self, None
        key = z.tobytes()
        if shared.at == key:
            return True
        self._z[:] = z
        shared.at = key
        return False

    def evaluate(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ψ (rows,), a (R K,), u (K − 1, 4)) at ``z`` (5K,): ψ of the kept rows as a new array,
        a and u as views of this thread's buffers."""
        if not self._load(np.ascontiguousarray(z, dtype=float)):
            self._shared.trigger()
        return self._psi[self._rows], self._a, self._u.reshape(-1, 4)

    def jacobian(self, z: np.ndarray) -> np.ndarray:
        """∂ψ/∂z (rows, 5K) of the kept rows at ``z``, a new array."""
        if not self._load(np.ascontiguousarray(z, dtype=float)):
            self._shared.trigger()
        jacobian = np.zeros(self._shape)
        jacobian.flat[self._target] = self._nonzeros[self._source]
        return jacobian

    def posterior(self, z: np.ndarray) -> Posterior:
        """:func:`posterior_function` at ``z`` (new arrays); :meth:`evaluate` at the same z then
        reads the results without another call."""
        self._load(np.ascontiguousarray(z, dtype=float))
        self._shared.posterior_trigger()
        tail, leverage, information, step, constant = self._shared.posterior_arrays
        t = self._shared.tail
        return Posterior(self._psi[self._rows], self._a.copy(), self._u.reshape(-1, 4).copy(),
                         float(self._psi @ self._psi), tail.reshape(t, t, order="F").copy(), leverage.copy(),
                         information.reshape(4, 4, order="F").copy(),
                         step.copy(), float(constant[0]))

    def step(self, z: np.ndarray, damping: float, scale: np.ndarray) -> tuple[float, np.ndarray, float, np.ndarray]:
        """:func:`~mpc_track.estimation.window.levenberg.levenberg_marquardt`'s step at ``z``: (F, δ,
        predicted reduction, new scale), δ and the scale as new arrays; :meth:`evaluate` at the
        same z then reads the results without another call."""
        damping_in, scale_in, cost, delta, predicted, new_scale = self._shared.step_arrays
        self._load(np.ascontiguousarray(z, dtype=float))
        damping_in[0] = damping
        scale_in[:] = scale
        self._shared.step_trigger()
        return float(cost[0]), delta.copy(), float(predicted[0]), new_scale.copy()
