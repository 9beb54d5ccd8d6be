"""The fish track after the mission: a smoother over a recorded run.

``mpc-track reprocess RUN_DIR`` reads ``RUN_DIR/run.jsonl`` (every detection of every
sample) and runs the run's own estimator (the header's settings) forward over the
detections again, smoothing as it goes:

- **window** (:class:`~mpc_track.estimation.WindowEstimator`): a fixed-lag smoother. Each
  ping's state is re-solved, robustly, at every ping while it stays in the window; the one
  kept is the last, smoothed by the ``window_pings`` − 1 pings after it
  (:meth:`~mpc_track.estimation.WindowEstimator.window_states`), with the covariance of
  that solve. A late arrival is judged with the pings on both sides of it — the YAPS idea,
  over a sliding window instead of the whole track.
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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from filterpy.kalman import rts_smoother

from mpc_track.config import TrackerConfig
from mpc_track.errors import ConfigError
from mpc_track.estimation import TdoaCascade, WindowEstimator, constant_velocity_model
from mpc_track.services.runlog import RunLogError, detection_from_dict, read_run_log
from mpc_track.services.scoring import record_from_run

__all__ = ["SmoothedTrack", "smooth_run", "reprocess_directory"]


@dataclass(frozen=True)
class SmoothedTrack:
    """The smoothed track of a run at its samples (k of them; NaN where no track yet).

    ``t_s`` (k,) sample times, s; ``position`` (k, 2) m; ``velocity`` (k, 2) m/s;
    ``covariance`` (k, 2, 2) m²; ``online`` (k, 2) the run's valid estimates (NaN: none).
    """

    t_s: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    covariance: np.ndarray
    online: np.ndarray


def smooth_run(run_log: str | Path) -> SmoothedTrack:
    """The run's estimator, smoothing, over the detections of ``run_log`` (module notes)."""
    header, samples = read_run_log(run_log)
    try:
        config = TrackerConfig.from_dict(header["tracker"])
    except (KeyError, ConfigError) as exc:
        raise RunLogError(f"{run_log}:1: the header cannot rebuild the estimator ({exc})") from None
    t = np.array([r["t_s"] for r in samples], float)
    smooth = _smooth_window if config.estimator == "window" else _smooth_cascade
    out_x, out_P = smooth(config, samples, t)
    online = np.array([r["estimate"]["position"] if r["estimate"]["position"] is not None else [np.nan] * 2
                       for r in samples], float).reshape(-1, 2)
    return SmoothedTrack(t, out_x[:, :2], out_x[:, 2:], out_P, online)


def _detections(record: dict) -> list:
    return [detection_from_dict(d) for d in record["detections"]]


def _carried(t_s: float, t_ping: float, x: np.ndarray, P: np.ndarray, psd: float) -> tuple[np.ndarray, np.ndarray]:
    """A ping's state (4,) and covariance carried to ``t_s`` by the CV model: x, P[:2, :2]."""
    F, Q = constant_velocity_model(t_s - t_ping, psd)
    return F @ x, (F @ P @ F.T + Q)[:2, :2]


def _smooth_window(config: TrackerConfig, samples: list[dict], t: np.ndarray):
    """Fixed-lag smoothing by the window estimator: the last state each ping had in the window."""
    estimator = WindowEstimator(config.window)
    final: dict[int, tuple[float, np.ndarray, np.ndarray]] = {}
    last_of_sample: dict[int, int] = {}  # sample index → serial of the newest ping it brought
    newest = -1
    for k, record in enumerate(samples):
        estimator.update(record["t_s"], _detections(record))
        for serial, t_ping, x, P in estimator.window_states():
            final[serial] = (t_ping, x, P)
            if serial > newest:  # serials grow as pings join the window (in any time order)
                newest = last_of_sample[k] = serial
    out_x, out_P = np.full((len(t), 4), np.nan), np.full((len(t), 2, 2), np.nan)
    for k, serial in last_of_sample.items():
        t_ping, x, P = final[serial]
        out_x[k], out_P[k] = _carried(t[k], t_ping, x, P, config.window.process_noise_psd)
    return out_x, out_P


def _smooth_cascade(config: TrackerConfig, samples: list[dict], t: np.ndarray):
    """Forward cascade + backward RTS smoother."""
    cfg = config.cascade
    cascade = TdoaCascade(cfg)
    # per ping: (sample index, x (4,), P (4, 4), t_s, starts a segment, manoeuvre)
    pings, last_t = [], None
    for k, record in enumerate(samples):
        estimate = cascade.update(record["t_s"], _detections(record))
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
    √trace of the smoothed covariance, and with ``truth.jsonl`` the RMSEs of both on the
    samples where the run had a valid estimate (and the smoother's on all of its own)."""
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
    result = {"samples": len(track.t_s), "smoothed_samples": int(smoothed.sum()), "online_samples": int(online.sum()),
              "smoothed_sigma_m_mean": float(sigma.mean()) if sigma.size else None,
              "online_vs_smoothed_rms_m": _rmse(
                  np.linalg.norm(track.position - track.online, axis=1)[smoothed & online])}
    truth_log = directory / "truth.jsonl"
    if truth_log.is_file():
        truth = record_from_run(run_log, truth_log)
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
    (directory / "reprocess.json").write_text(json.dumps(result, indent=2))
    return result
