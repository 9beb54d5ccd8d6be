"""The search of each ping: the warm solve, the other starts, and the restart test.

The window's robust cost is not convex, so one warm solve from the last solution can settle in
a wrong basin (a velocity bent by late arrivals; a turn read as late arrivals). When a ping of
the newest ``recheck_pings`` has more arrivals flagged than the channel's multipath explains
(any, below 1/p receivers: :func:`_unexplained`) the same problem is also solved from other
starts — the plain least-squares solution (every arrival Gaussian), a tolerant one (arrivals up
to 6 σ late direct), a loose one (every step at the manoeuvre's q), a turn or a course change at
each of those pings (:class:`~mpc_track.estimation.window.starts.Starts`) — and the lowest cost
wins: one objective, no threshold. When the newest ping has such flagged arrivals, the window
is not valid or it holds fewer than ``COLD_START_PINGS`` pings, it is also solved cold (the
broad prior in place of the arrival cost); the cheapest
cold solution replaces the warm one when its cost without the arrival cost is lower by more
than the χ²(4) quantile ``restart_probability``: a likelihood-ratio test that the arrival cost
(4 dof) contradicts the window's data. Every other minimum found is returned as a hypothesis
(:mod:`~mpc_track.estimation.window.hypotheses`). docs/window-estimator.md: "Starts".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from mpc_track.estimation.core.channel import AssumedChannel
from mpc_track.estimation.core.quantiles import chi2_quantile
from mpc_track.estimation.window.config import WindowConfig
from mpc_track.estimation.window.hypotheses import Hypothesis
from mpc_track.estimation.window.problem import Kept, Solution, solve_window, valid_window
from mpc_track.estimation.window.starts import Fixes, Starts

__all__ = ["COLD_START_PINGS", "TOLERANT_EPSILON", "Search", "Searched"]

# ε of the tolerant start: arrivals up to 6 σ late count as direct (exp(−6²/2))
TOLERANT_EPSILON = math.exp(-18.0)
# a window shorter than this is solved cold at each ping (what min_pings 4 did through validity)
COLD_START_PINGS = 4


@dataclass
class Searched:
    """What a ping's search found: the ``solution`` and its arrival cost (``prior_mean``,
    ``prior_root``), the other local ``minima`` (with their own arrival costs), whether a cold
    solution replaced the warm one (``reinitialised``) and the counts of ``cold_solves`` tried
    and of solves that did not converge (``not_converged``)."""

    solution: Solution
    prior_mean: np.ndarray
    prior_root: np.ndarray
    minima: list[Hypothesis] = field(default_factory=list)
    reinitialised: bool = False
    cold_solves: int = 0
    not_converged: int = 0


class Search:
    """The search of the window under ``config`` and ``channel`` (its restart threshold, its
    loose model and its broad prior, fixed once)."""

    def __init__(self, config: WindowConfig, channel: AssumedChannel):
        self.config, self.channel = config, channel
        cfg = config
        self.restart_threshold = chi2_quantile(cfg.restart_probability, 4)
        # the loose start's model: every step as free as a manoeuvre
        self.loose = replace(cfg, process_noise_psd=cfg.maneuver_psd,
                             maneuver_psd=cfg.maneuver_psd * cfg.maneuver_psd / cfg.process_noise_psd)
        #: the broad prior's root, of the first state and of a cold solve
        self.broad_root = np.diag([1 / cfg.initial_position_sigma_m] * 2 + [1 / cfg.initial_velocity_sigma_mps] * 2)

    def _run(self, kept: list[Kept], counted: Searched | None, z0: np.ndarray, prior_mean: np.ndarray,
             prior_root: np.ndarray, robust: bool = True, epsilon: float | None = None,
             config: WindowConfig | None = None, warm: bool = False) -> Solution:
        solution = solve_window(kept, z0, prior_mean, prior_root, config or self.config, self.channel, robust,
                                epsilon, warm)
        if counted is not None:
            counted.not_converged += not solution.converged
        return solution

    def __call__(self, kept: list[Kept], fixes: Fixes, z: np.ndarray, prior_mean: np.ndarray,
                 prior_root: np.ndarray, epsilon: float) -> Searched:
        """Search the window of the pings ``kept`` (their fixes from ``fixes``) from the last
        solution with the new ping, ``z``, under the arrival cost (``prior_mean``,
        ``prior_root``) and the late-only mixture's ``epsilon``: solve it warm; when an arrival
        of the newest pings is flagged, also from the plain least-squares solution and the other
        starts, keeping the lower robust cost; and cold when in doubt (:meth:`_restart`). The
        solutions not kept are the ``minima``, with their priors (after a restart: the other
        cold solutions and the warm rival)."""
        ours = prior_mean, prior_root
        starts = Starts(kept, fixes, self.config, self.channel, epsilon)
        warm = self._run(kept, None, z, prior_mean, prior_root, epsilon=epsilon, warm=True)
        found = Searched(warm, prior_mean, prior_root, not_converged=int(not warm.converged))  # _run counts the rest
        problem = warm.solved
        recent = problem.ping_of >= problem.K - self.config.recheck_pings
        newest = problem.ping_of == problem.K - 1
        if _unexplained(problem.flagged(warm.z), problem.ping_of, recent, self.channel.multipath_probability):
            plain = self._run(kept, found, warm.z, prior_mean, prior_root, robust=False)
            tolerant = self._run(kept, found, warm.z, prior_mean, prior_root, epsilon=TOLERANT_EPSILON)
            loose = self._run(kept, found, warm.z, prior_mean, prior_root, epsilon=epsilon, config=self.loose)
            others = [plain.z, tolerant.z, loose.z] + starts.manoeuvres(warm.z) + starts.segments(warm.z)
            for z0 in others:
                other = self._run(kept, found, z0, prior_mean, prior_root, epsilon=epsilon)
                if other.cost < warm.cost:
                    warm, other = other, warm
                found.minima.append(Hypothesis(other, *ours))
        found.solution = warm
        flagged = warm.solved.flagged(warm.z)
        # the first pings are solved cold whatever min_pings: a start on the mirror root of the
        # first fixes is left while the window is short (docs/window-estimator.md, "First lock")
        doubt = (_unexplained(flagged, problem.ping_of, newest, self.channel.multipath_probability)
                 or len(kept) < COLD_START_PINGS
                 or not valid_window(warm, flagged, len(kept), self.config))
        if doubt and len(kept) >= 2:
            self._restart(kept, starts, found, epsilon)
        return found

    def _restart(self, kept: list[Kept], starts: Starts, found: Searched, epsilon: float) -> None:
        """Solve the window cold from ``starts`` (each cold solution also as a start of the
        warm problem, the cheaper of it and the warm solution kept); the cheapest cold solution
        replaces the warm one when its cost without the arrival cost is lower by more than the
        χ²(4) test's quantile, the warm one then a rival hypothesis whose whole-track cost is
        above the cold one's by the test's margin."""
        ours = found.prior_mean, found.prior_root
        warm = found.solution
        colds = []
        for z_cold in starts.cold(warm.z):
            found.cold_solves += 1
            cold = self._run(kept, found, z_cold, z_cold[:4].copy(), self.broad_root, epsilon=epsilon)
            # the cold solution as a start of the warm problem (same objective: the lower cost wins)
            rewarmed = self._run(kept, found, cold.z, *ours, epsilon=epsilon)
            if rewarmed.cost < warm.cost:
                warm, rewarmed = rewarmed, warm
            found.minima.append(Hypothesis(rewarmed, *ours))
            if cold.converged:
                colds.append(Hypothesis(cold, z_cold[:4].copy(), self.broad_root))
        found.solution = warm
        if not colds:
            return
        colds.sort(key=lambda h: h.solution.cost)
        cold = colds[0].solution
        margin = warm.solved.data_cost(warm.z) - self.restart_threshold - cold.solved.data_cost(cold.z)
        if margin > 0:
            # should the restart be wrong, the pings that follow undo it
            rival = Hypothesis(warm, *ours, offset=cold.cost + margin - warm.cost)
            found.minima[:] = colds[1:] + [rival]
            found.solution = cold
            found.prior_mean, found.prior_root = colds[0].prior_mean, colds[0].prior_root
            found.reinitialised = True


def _unexplained(flagged: np.ndarray, ping_of: np.ndarray, among: np.ndarray, late_probability: float) -> bool:
    """Whether a ping of the arrivals ``among`` (bool, as ``flagged``) has more arrivals
    ``flagged`` than the channel's multipath explains: more than its expected count of late
    arrivals m·p rounded down — any flag while m < 1/p (20 receivers at the default 5 %).

    With many receivers a late arrival in a ping is the rule, not a sign of a wrong track
    (98 % of pings at 192 boats and 2 % multipath); searching every such ping from every start
    and cold cost a 192-boat run 12 cold solves and 1.9 s of estimation per ping."""
    pings = ping_of[among]
    late = np.bincount(pings, weights=flagged[among])
    heard = np.bincount(pings)
    return bool(np.any(late > np.floor(heard * late_probability)))
