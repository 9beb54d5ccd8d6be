"""The fish track after the mission: a smoother over a recorded run.

``mpc-track reprocess RUN_DIR`` reads ``RUN_DIR/run.jsonl`` (every detection of every
sample) and runs the run's own estimator (the header's settings) forward over the
detections again, smoothing as it goes:

- **window** (:class:`~mpc_track.estimation.WindowEstimator`): a fixed-lag smoother. Each
  ping's state is re-solved, robustly, at every ping while it stays in the window; the one
  kept is the last, smoothed by the ``window_pings`` − 1 pings after it
  (:meth:`~mpc_track.estimation.WindowEstimator.window_states`), with the covariance of
  that solve. A late arrival is judged with the pings on both sides of it — the YAPS idea,
  over a sliding window instead of the whole track. The smoother's process noise is chosen
  from the run itself: the window runs with q × each of :data:`SMOOTHER_Q_FACTORS` (q the run's
  ``process_noise_psd``, below its ``maneuver_psd``), and the pass whose newest states best
  predict the next three-receiver fixes wins — the prediction-error decomposition of the
  likelihood, with each ping's term Gaussian, ½ min(dᵀS⁻¹d, 16) + ½ ln det S, d the fix less
  the prediction, S = F P Fᵀ + Q + the fix's covariance (:func:`predictive_cost`; capped at 4σ
  so a fix bent by multipath counts as an outlier, not as evidence for a larger q). A fish
  sized to q keeps q (the default channel, 5 of 5 seeds); an erratic one, whose bursts the
  online q was not sized for, picks 3 × (4 of 5) or 10 × (1 of 5), which took its smoothed
  RMSE from 0.84 to 0.72 × the online one (benchmarks/robustness.py --smooth, 20 seeds; the
  other conditions kept their ratios). The passes cost the reprocessing 3 × the time; the
  online run is not changed (its q stays the one it was configured with).
- **cascade** (:class:`~mpc_track.estimation.TdoaCascade`): stage 3's posterior at every ping,
  and filterpy's Rauch–Tung–Striebel smoother backwards over it, segment by segment (a
  restart of the filters starts a new segment: the smoother must not pull one track into
  another). Its prior between pings is the cascade's constant-velocity model with its
  process noise q, and its manoeuvre noise at the pings the cascade read as manoeuvres.

The smoothed state of the last ping of each sample is carried to the sample's time (the
constant-velocity prediction), so it compares, sample by sample, with the estimate the run
acted on and, when ``RUN_DIR/truth.jsonl`` is there, with the truth. Writes
``smoothed.jsonl`` (one line per sample with a track: time s, position m ENU,
velocity m/s, position covariance m², the online estimate) and ``reprocess.json`` (RMSEs).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from filterpy.kalman import rts_smoother

from mpc_track.config import TrackerConfig
from mpc_track.errors import EstimationError
from mpc_track.estimation import (
    AssumedChannel,
    FixCandidate,
    TdoaCascade,
    WindowEstimator,
    constant_velocity_model,
)
from mpc_track.estimation.core.crlb import BiasConsider
from mpc_track.estimation.core.fix import solve_fix
from mpc_track.estimation.core.grouping import Ping, pings_of_tag
from mpc_track.estimation.core.spd import log_det, spd_factor, spd_solve
from mpc_track.estimation.reference import corrected_batches
from mpc_track.estimation.window.estimator import WindowConfig
from mpc_track.services.runs.record import RunRecord
from mpc_track.services.runs.runlog import RunLogError, detection_from_dict
from mpc_track.services.sim.scores import CHI2_2DOF_3SIGMA, nees

__all__ = ["SMOOTHER_Q_FACTORS", "SmoothedTrack", "predictive_cost", "reprocess_directory", "smooth_run"]


#: the window smoother's candidate process noises, as multiples of the run's q (module notes)
SMOOTHER_Q_FACTORS = (1.0, 3.0, 10.0)
_PREDICTIVE_CAP = 16.0  # a fix more than 4σ off its prediction counts as this


@dataclass(frozen=True)
class SmoothedTrack:
    """The smoothed track of a run at its samples (k of them; NaN where no track yet).

    ``t_s`` (k,) sample times, s; ``position`` (k, 2) m; ``velocity`` (k, 2) m/s;
    ``covariance`` (k, 2, 2) m²; ``online`` (k, 2) the run's valid estimates (NaN: none);
    ``process_noise_psd`` the smoother's q, m²/s³, and ``predictive_costs`` {q: the summed
    :func:`predictive_cost` of its pass} for the window (empty for the cascade, whose RTS
    smoother keeps the run's q).
    """

    t_s: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    covariance: np.ndarray
    online: np.ndarray
    process_noise_psd: float
    predictive_costs: dict


def smooth_run(run_log: str | Path) -> SmoothedTrack:
    """The run's estimator, smoothing, over the detections of ``run_log`` (module notes)."""
    run = RunRecord.read(run_log)
    config, samples = run.tracker, run.samples
    t = np.array([r["t_s"] for r in samples], float)
    if config.estimator == "window":
        out_x, out_P, q, costs = _smooth_window(config, samples, t)
    else:
        (out_x, out_P), q, costs = _smooth_cascade(config, samples, t), config.cascade.process_noise_psd, {}
    _add_consider(out_x, out_P, samples, config.channel)
    online = np.array([r["estimate"]["position"] if r["estimate"]["position"] is not None else [np.nan] * 2
                       for r in samples], float).reshape(-1, 2)
    return SmoothedTrack(t, out_x[:, :2], out_x[:, 2:], out_P, online, q, costs)


def _detections(record: dict) -> list:
    return [detection_from_dict(d) for d in record["detections"]]


def _add_consider(out_x: np.ndarray, out_P: np.ndarray, samples: list[dict], channel: AssumedChannel) -> None:
    """Add to each smoothed position covariance the *consider* covariance of the biases the
    run's estimator adds to its estimate (the ``channel``'s ``receiver_position_bias_sigma_m``
    and ``clock_offset_sigma_s``: what they do to one fix of the sample's receivers, the last
    three-receiver geometry for a sample with fewer): smoothing averages no bias either
    (a receiver's 2 ms clock offset left 22 % of the smoothed samples outside 3σ without it)."""
    consider = BiasConsider(channel.receiver_position_bias_sigma_m, channel.clock_offset_sigma_s,
                            channel.sound_speed_mps)
    h = 0.0
    for k, record in enumerate(samples):
        heard = {d["receiver_id"]: d for d in record["detections"]}
        receivers = np.array([d["receiver_position"] for d in heard.values()], float).reshape(-1, 2)
        if heard:
            h = float(next(iter(heard.values()))["depth_m"]) - channel.receiver_depth_m
        if np.all(np.isfinite(out_x[k])):
            out_P[k] += consider(out_x[k, :2], receivers if len(receivers) >= 3 else None, h)


def _carried(t_s: float, t_ping: float, x: np.ndarray, P: np.ndarray, psd: float) -> tuple[np.ndarray, np.ndarray]:
    """A ping's state (4,) and covariance carried to ``t_s`` by the CV model: x, P[:2, :2]."""
    F, Q = constant_velocity_model(t_s - t_ping, psd)
    return F @ x, (F @ P @ F.T + Q)[:2, :2]


def predictive_cost(ping: Ping, state: tuple[float, np.ndarray, np.ndarray], config: WindowConfig,
                    channel: AssumedChannel) -> float | None:
    """One ping's term of the smoother's choice of q (module notes): ½ min(dᵀS⁻¹d, 16) + ½ ln det S.

    ``state`` is (t s, x (4,), P (4, 4)), the window's newest state before ``ping``; it is
    predicted to the ping's first arrival with ``config.process_noise_psd``; d is the ping's
    fix in the assumed ``channel`` (of its roots the one nearest the prediction) less the
    predicted position, S the predicted position covariance plus the fix's. None for a ping
    of fewer than three receivers or without a fix.
    """
    fixes = _ping_fixes(ping, channel)
    return None if fixes is None else _predictive_term(*fixes, state, config.process_noise_psd)


def _ping_fixes(ping: Ping, channel: AssumedChannel) -> tuple[float, list[FixCandidate]] | None:
    """(first arrival s, fix candidates) of a ping heard by three receivers or more; else None."""
    if len(ping.toa_s) < 3:
        return None
    c = channel.sound_speed_mps
    try:
        fixes = solve_fix(ping.receiver_positions, ping.toa_s, ping.depth_m - channel.receiver_depth_m, c,
                          (c * channel.toa_sigma_s) ** 2, channel.receiver_position_sigma_m**2)
    except EstimationError:
        return None
    return float(np.min(ping.toa_s)), fixes


def _predictive_term(t_s: float, fixes: list[FixCandidate], state: tuple[float, np.ndarray, np.ndarray],
                     psd: float) -> float | None:
    """:func:`predictive_cost` of the fix candidates ``fixes`` of a ping first heard at ``t_s``."""
    t0, x0, P0 = state
    F, Q = constant_velocity_model(t_s - t0, psd)
    predicted = (F @ x0)[:2]
    fix = min(fixes, key=lambda f: float(np.sum((f.position - predicted) ** 2)), default=None)
    if fix is None:
        return None
    factor = spd_factor((F @ P0 @ F.T + Q)[:2, :2] + fix.covariance)
    if factor is None:
        return None
    d = fix.position - predicted
    return 0.5 * min(float(d @ spd_solve(factor, d)), _PREDICTIVE_CAP) + 0.5 * log_det(factor)


def _sample_fixes(detections: list[list], config: WindowConfig, channel: AssumedChannel) -> list[list]:
    """Per sample, the (first arrival, fix candidates) of each of its pings of the tracked tag
    (:func:`_ping_fixes`): the same for every candidate q, so computed once."""
    tag, out = config.tag_id, []
    for batch in detections:
        pings, tag, _, _ = pings_of_tag(batch, tag, channel.sound_speed_mps, channel.timing_slack_s)
        out.append([fixes for ping in pings if (fixes := _ping_fixes(ping, channel)) is not None])
    return out


def _window_pass(config: WindowConfig, channel: AssumedChannel, samples: list[dict], detections: list[list],
                 fixes: list[list]):
    """The window over the run (``detections`` and ``fixes`` per sample): the last state of
    each ping (serial → (t, x, P)), the samples that brought a new ping (sample index →
    serial) and the summed :func:`predictive_cost`."""
    estimator = WindowEstimator(config, channel)
    final: dict[int, tuple[float, np.ndarray, np.ndarray]] = {}
    last_of_sample: dict[int, int] = {}
    newest, newest_state, cost = -1, None, 0.0
    for k, record in enumerate(samples):
        if newest_state is not None:
            terms = (_predictive_term(t_s, candidates, newest_state, config.process_noise_psd)
                     for t_s, candidates in fixes[k])
            cost += sum(term for term in terms if term is not None)
        estimator.update(record["t_s"], detections[k])
        for serial, t_ping, x, P in estimator.window_states():
            final[serial] = (t_ping, x, P)
            if serial > newest:  # serials grow as pings join the window (in any time order)
                newest = last_of_sample[k] = serial
                newest_state = (t_ping, x, P)
    return final, last_of_sample, cost


def _smooth_window(config: TrackerConfig, samples: list[dict], t: np.ndarray):
    """Fixed-lag smoothing by the window estimator: the last state each ping had in the window,
    from the pass whose q predicts the fixes best (module notes)."""
    window = config.window
    psds = [window.process_noise_psd * f for f in SMOOTHER_Q_FACTORS
            if f == 1.0 or window.process_noise_psd * f < window.maneuver_psd]
    detections = corrected_batches(config.reference_tag, config.channel, [_detections(r) for r in samples])
    fixes = _sample_fixes(detections, window, config.channel)
    passes = {q: _window_pass(replace(window, process_noise_psd=q), config.channel, samples, detections, fixes)
              for q in psds}
    q = min(passes, key=lambda psd: passes[psd][2])
    final, last_of_sample, _ = passes[q]
    out_x, out_P = np.full((len(t), 4), np.nan), np.full((len(t), 2, 2), np.nan)
    for k, serial in last_of_sample.items():
        t_ping, x, P = final[serial]
        out_x[k], out_P[k] = _carried(t[k], t_ping, x, P, q)
    return out_x, out_P, q, {psd: passes[psd][2] for psd in psds}


def _smooth_cascade(config: TrackerConfig, samples: list[dict], t: np.ndarray):
    """Forward cascade + backward RTS smoother."""
    cfg = config.cascade
    cascade = TdoaCascade(cfg, config.channel)
    # per ping: (sample index, x (4,), P (4, 4), t_s, starts a segment, manoeuvre)
    pings: list[tuple[int, np.ndarray, np.ndarray, float, bool, bool]] = []
    last_t: float | None = None
    batches = corrected_batches(config.reference_tag, config.channel, [_detections(r) for r in samples])
    for k, (record, batch) in enumerate(zip(samples, batches)):
        estimate = cascade.update(record["t_s"], batch)
        state = cascade.state
        if state is None or state.t_s == last_t or not math.isfinite(state.t_s):
            continue
        last_t = state.t_s
        xkf = state.xkf
        pings.append((k, xkf.x.copy(), xkf.P.copy(), xkf.t_s,
                      not pings or bool(estimate.info.get("reinitialised")), bool(estimate.info.get("maneuver"))))
    out_x, out_P = np.full((len(t), 4), np.nan), np.full((len(t), 2, 2), np.nan)
    starts = [i for i, p in enumerate(pings) if p[4]] + [len(pings)]
    for a, b in zip(starts[:-1], starts[1:]):
        segment = pings[a:b]
        Xs = np.array([p[1] for p in segment])
        Ps = np.array([p[2] for p in segment])
        Fs, Qs = [np.eye(4)], [np.zeros((4, 4))]
        for prev, cur in zip(segment[:-1], segment[1:]):
            F, Q = constant_velocity_model(cur[3] - prev[3], cfg.maneuver_psd if cur[5] else cfg.process_noise_psd)
            Fs.append(F)
            Qs.append(Q)
        xs, ps = (Xs, Ps) if len(segment) < 2 else rts_smoother(Xs, Ps, Fs, Qs)[:2]
        for (k, _, _, t_ping, _, _), x, P in zip(segment, xs, ps):
            out_x[k], out_P[k] = _carried(t[k], t_ping, x, P, cfg.process_noise_psd)
    return out_x, out_P


def _rmse(error: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(error**2))) if error.size else None


def reprocess_directory(directory: str | Path) -> dict:
    """Smooth ``directory/run.jsonl``, write ``smoothed.jsonl`` and ``reprocess.json`` there,
    and return the comparison: samples with a smoothed / an online estimate, the mean
    √trace of the smoothed covariance, the smoother's q (m²/s³) and each candidate's
    predictive cost (window), and with ``truth.jsonl`` the RMSEs of both on the samples where
    the run had a valid estimate (and the smoother's on all of its own) and the fraction of
    smoothed samples more than 3σ off the truth (χ²(2) > 11.83, as the simulator scores)."""
    directory = Path(directory)
    run_log = directory / "run.jsonl"
    if not run_log.is_file():
        raise RunLogError(f"{directory}: no run.jsonl (give a directory written by mpc-track simulate or run)")
    track = smooth_run(run_log)
    smoothed = np.all(np.isfinite(track.position), axis=1)
    online = np.all(np.isfinite(track.online), axis=1)
    with (directory / "smoothed.jsonl").open("w", encoding="utf-8") as out:
        for k in np.flatnonzero(smoothed):
            out.write(json.dumps({"t_s": float(track.t_s[k]), "position": track.position[k].tolist(),
                                  "velocity": track.velocity[k].tolist(), "covariance": track.covariance[k].tolist(),
                                  "online": track.online[k].tolist() if online[k] else None}) + "\n")
    sigma = np.sqrt(np.trace(track.covariance[smoothed], axis1=1, axis2=2))
    result: dict[str, Any] = {
        "samples": len(track.t_s), "smoothed_samples": int(smoothed.sum()), "online_samples": int(online.sum()),
        "smoother_process_noise_psd": track.process_noise_psd,
        "predictive_costs": {f"{q:g}": cost for q, cost in track.predictive_costs.items()},
        "smoothed_sigma_m_mean": float(sigma.mean()) if sigma.size else None,
        "online_vs_smoothed_rms_m": _rmse(np.linalg.norm(track.position - track.online, axis=1)[smoothed & online])}
    truth_log = directory / "truth.jsonl"
    if truth_log.is_file():
        truth = RunRecord.read(run_log, truth_log).scored()
        keep = np.isin(track.t_s, truth.sample_t_s)
        target = np.full((len(track.t_s), 2), np.nan)
        target[keep] = truth.target_at_sample
        both = smoothed & online & keep
        result.update({
            "rmse_online_m": _rmse(np.linalg.norm(track.online - target, axis=1)[both]),
            "rmse_smoothed_m": _rmse(np.linalg.norm(track.position - target, axis=1)[both]),
            "rmse_smoothed_all_m": _rmse(np.linalg.norm(track.position - target, axis=1)[smoothed & keep]),
        })
        if result["rmse_online_m"]:
            result["smoothed_over_online"] = result["rmse_smoothed_m"] / result["rmse_online_m"]
        scored = smoothed & keep
        m2 = nees(track.position[scored] - target[scored], track.covariance[scored])
        result["smoothed_outside_3sigma_fraction"] = float(np.mean(m2 > CHI2_2DOF_3SIGMA)) if m2.size else None
    (directory / "reprocess.json").write_text(json.dumps(result, indent=2))
    return result
