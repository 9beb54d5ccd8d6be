"""The constant-velocity state of a tracked tag and its two operations, written once: the
prediction and the Kalman update (both filterpy's).

State x = (e, n, v_e, v_n) (m, m/s) with covariance P (m², (m/s)²) at time t_s. The
motion model is white-noise acceleration of spectral density q per axis
(:func:`constant_velocity_model`); a measurement is linear, z = H x + n, n ~ N(0, R) — a
fix (H = [I₂ 0]) or the XKF's pseudo-measurement of range differences (H = [H(x̄) 0]).

:meth:`CvState.update` runs filterpy's ``KalmanFilter.update`` (Joseph form) with S⁻¹ by
Cholesky (:mod:`mpc_track.estimation.core.spd`) instead of filterpy's default ``inv``, and also
returns what the gates need: χ² = νᵀS⁻¹ν and log det 2πS.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from types import ModuleType

import numpy as np

from mpc_track.errors import EstimationError
from mpc_track.estimation.core.spd import SpdFactor, log_det, spd_factor, spd_solve

__all__ = ["CvState", "Update", "constant_velocity_model", "load_kalman", "position_rows"]

_LOG_2PI = math.log(2.0 * math.pi)


def constant_velocity_model(dt_s: float, process_noise_psd: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition F and process noise Q of the constant-velocity model over ``dt_s``.

    State (e, n, v_e, v_n); white-noise acceleration of spectral density q per axis:
    F = [[I, Δt I], [0, I]], Q = q [[Δt³/3 I, Δt²/2 I], [Δt²/2 I, Δt I]] (|Δt| in Q, so a
    negative Δt extrapolates backwards with growing uncertainty).

    Parameters
    ----------
    dt_s : float
        Δt, s.
    process_noise_psd : float
        q, m²/s³, ≥ 0.

    Returns
    -------
    F, Q : numpy.ndarray, shape (4, 4)
    """
    dt, q = float(dt_s), float(process_noise_psd)
    a = abs(dt)
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    q11, q12, q22 = q * a**3 / 3.0, q * a * a / 2.0, q * a
    Q = np.array([[q11, 0, q12, 0], [0, q11, 0, q12], [q12, 0, q22, 0], [0, q12, 0, q22]])
    return F, Q


@functools.cache
def load_kalman() -> ModuleType:
    """filterpy's Kalman filter module, imported on first use: it imports scipy.stats (through
    filterpy.stats), 0.5 s that a process which never filters need not pay. A service calls
    it while it starts, so its first sample does not pay it either."""
    import filterpy.kalman

    return filterpy.kalman


def position_rows(H: np.ndarray) -> np.ndarray:
    """The (k, 4) measurement matrix [H 0] of a (k, 2) Jacobian with respect to the position."""
    return np.hstack([H, np.zeros_like(H)])


class _CholeskyInverse:
    """filterpy's ``inv`` hook: S⁻¹ by Cholesky, keeping the factor for χ² and log det; a
    non-positive-definite S raises (filterpy would silently invert it)."""

    __slots__ = ("factor",)

    def __init__(self) -> None:
        self.factor: SpdFactor | None = None  # of the last S inverted

    def __call__(self, S: np.ndarray) -> np.ndarray:
        self.factor = spd_factor(S)
        if self.factor is None:
            raise EstimationError("the innovation covariance S = HPHᵀ + R is not positive definite")
        return spd_solve(self.factor, np.eye(len(S)))


@dataclass(frozen=True, eq=False)
class Update:
    """The outcome of one Kalman update.

    Attributes
    ----------
    state : CvState
        The posterior (the prior's time).
    chi2 : float
        νᵀS⁻¹ν of the innovation ν = z − Hx⁻, S = HP⁻Hᵀ + R; inf if S is not positive
        definite (then ``state`` is the prior).
    log_det_2pi_s : float
        log det(2πS) (inf likewise): −½(χ² + this) is the log density of z.
    """

    state: CvState
    chi2: float
    log_det_2pi_s: float


@dataclass(frozen=True, eq=False)
class CvState:
    """A Gaussian constant-velocity state: mean ``x`` (4,), covariance ``P`` (4, 4) at ``t_s``.

    Immutable: :meth:`predict`, :meth:`inflate` and :meth:`update` return new states, so a
    state can be kept (to undo a ping) without copying. ``t_s`` may be −inf for a prior whose
    time is not known yet (:meth:`at` stamps it).
    """

    x: np.ndarray
    P: np.ndarray
    t_s: float

    @classmethod
    def from_fix(cls, position, covariance, t_s: float, velocity_sigma_mps: float) -> CvState:
        """A state at rest at ``position`` (2,) with its (2, 2) ``covariance`` and each velocity
        component N(0, ``velocity_sigma_mps``²)."""
        x = np.array([position[0], position[1], 0.0, 0.0])
        P = np.zeros((4, 4))
        P[:2, :2] = covariance
        P[2:, 2:] = np.eye(2) * velocity_sigma_mps**2
        return cls(x, P, t_s)

    @property
    def position(self) -> np.ndarray:
        return self.x[:2]

    @property
    def speed_mps(self) -> float:
        return math.hypot(self.x[2], self.x[3])

    @property
    def position_sigma_m(self) -> float:
        """√trace of the position covariance, m."""
        return math.sqrt(max(float(self.P[0, 0] + self.P[1, 1]), 0.0))

    def at(self, t_s: float) -> CvState:
        """The same mean and covariance, stamped ``t_s``."""
        return CvState(self.x, self.P, t_s)

    def predict(self, t_s: float, process_noise_psd: float) -> CvState:
        """x⁻ = F x, P⁻ = F P Fᵀ + Q over t_s − self.t_s (:func:`constant_velocity_model`)."""
        F, Q = constant_velocity_model(t_s - self.t_s, process_noise_psd)
        x, P = load_kalman().predict(self.x, self.P, F, Q)
        return CvState(x, P, t_s)

    def inflate(self, extra_covariance: np.ndarray) -> CvState:
        """P + ``extra_covariance`` (4, 4): a prior widened by a hypothesis (a manoeuvre)."""
        return CvState(self.x, self.P + extra_covariance, self.t_s)

    def update(self, z: np.ndarray, H: np.ndarray, R: np.ndarray) -> Update:
        """Kalman update with z (k,) = H (k, 4) x + N(0, R (k, k)).

        filterpy's ``KalmanFilter.update``: K = P⁻HᵀS⁻¹, x = x⁻ + Kν, P = (I − KH)P⁻(I − KH)ᵀ +
        KRKᵀ (Joseph form: stays symmetric positive definite), then symmetrised.
        """
        kf = load_kalman().KalmanFilter(dim_x=4, dim_z=len(z))
        kf.x, kf.P = self.x, self.P
        kf.inv = inverse = _CholeskyInverse()
        try:
            kf.update(z, R=R, H=H)
        except EstimationError:
            return Update(self, math.inf, math.inf)
        factor = inverse.factor
        assert factor is not None  # kf.update inverted S through the hook, which raised if it could not
        nu = kf.y
        chi2 = float(nu @ spd_solve(factor, nu))
        log_det_2pi_s = log_det(factor) + len(nu) * _LOG_2PI
        return Update(CvState(kf.x, 0.5 * (kf.P + kf.P.T), self.t_s), chi2, log_det_2pi_s)
