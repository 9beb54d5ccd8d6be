"""What a receiver reports of one ping, and what really happened to it.

A :class:`Detection` carries only what the receiver knows (its id, the stamped time of
arrival, its GPS position, the tag's id and transmitted depth); a :class:`PingTruth` holds the
true geometry and every random outcome of the ping for all the receivers asked, for the
simulator's scoring. The estimator only ever sees detections.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mpc_track.models.checks import finite_float as _finite
from mpc_track.models.checks import nonnegative_int as _nonnegative_int
from mpc_track.models.checks import readonly as _readonly
from mpc_track.models.errors import ModelError

__all__ = ["Detection", "PingTruth"]


@dataclass(frozen=True, eq=False)
class Detection:
    """One ping as a receiver reports it — no true values.

    Attributes
    ----------
    receiver_id : int
        Which receiver heard it.
    toa_s : float
        Time of arrival as stamped (with timestamp error and any multipath delay), s.
    receiver_position : numpy.ndarray, shape (2,)
        Receiver position as reported (with GPS error), (east, north) m, read-only.
    tag_id : int
        The id transmitted by the tag.
    depth_m : float
        The depth transmitted by the tag, m positive down.
    snr_db : float
        Illustrative signal-to-noise ratio, dB (see
        :class:`~mpc_track.models.acoustics_params.ChannelParams`).
    """

    receiver_id: int
    toa_s: float
    receiver_position: np.ndarray
    tag_id: int
    depth_m: float
    snr_db: float = field(default=math.nan)

    def __post_init__(self):
        _nonnegative_int(self.receiver_id, "receiver_id")
        _nonnegative_int(self.tag_id, "tag_id")
        object.__setattr__(self, "toa_s", _finite(self.toa_s, "toa_s"))
        object.__setattr__(self, "depth_m", _finite(self.depth_m, "depth_m"))
        object.__setattr__(self, "snr_db", float(self.snr_db))
        p = np.array(self.receiver_position, dtype=float)
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise ModelError(f"receiver_position must be a finite (2,) array, got {p!r}")
        object.__setattr__(self, "receiver_position", _readonly(p))

    @classmethod
    def _trusted(cls, receiver_id: int, toa_s: float, receiver_position: np.ndarray, tag_id: int,
                 depth_m: float, snr_db: float) -> Detection:
        # For propagate(): every value is already checked and of its type; the position is
        # a fresh row that nobody else holds.
        self = object.__new__(cls)
        self.__dict__.update(receiver_id=receiver_id, toa_s=toa_s,
                             receiver_position=_readonly(receiver_position), tag_id=tag_id,
                             depth_m=depth_m, snr_db=snr_db)
        return self

    def __eq__(self, other):
        if not isinstance(other, Detection):
            return NotImplemented
        return (self.receiver_id == other.receiver_id and self.toa_s == other.toa_s
                and np.array_equal(self.receiver_position, other.receiver_position)
                and self.tag_id == other.tag_id and self.depth_m == other.depth_m
                and (self.snr_db == other.snr_db
                     or (math.isnan(self.snr_db) and math.isnan(other.snr_db))))

    # unhashable, as equality is by value; mypy allows None over object's __hash__ only with this
    # (typeshed marks its own unhashable classes the same way)
    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, eq=False)
class PingTruth:
    """What really happened to one ping, for every receiver asked (heard or not).

    All arrays are read-only and indexed like the ``receiver_ids`` given to
    :meth:`~mpc_track.models.acoustics.AcousticChannel.propagate`.

    Attributes
    ----------
    emit_time_s : float
        Emission time t_e, s.
    tag_id : int
    tag_position : numpy.ndarray, shape (2,)
        True tag position at emission, m.
    tag_depth_m : float
        True tag depth, m positive down.
    receiver_ids : numpy.ndarray of int, shape (n,)
    receiver_positions : numpy.ndarray, shape (n, 2)
        True receiver positions at the (direct-path) arrival time, m.
    slant_range_m : numpy.ndarray, shape (n,)
        ρ_i, m.
    arrival_time_s : numpy.ndarray, shape (n,)
        Direct-path arrival t_e + ρ_i / c, s, without timestamp error or multipath.
    detection_probability : numpy.ndarray, shape (n,)
    detected : numpy.ndarray of bool, shape (n,)
    multipath : numpy.ndarray of bool, shape (n,)
        Whether the stamped arrival is a late one (only meaningful where detected).
    multipath_delay_s : numpy.ndarray, shape (n,)
        δ_i, s (0 where no multipath).
    toa_error_s : numpy.ndarray, shape (n,)
        Timestamp error ε_i plus the clock error o_i + d_i·t_i, s.
    position_error_m : numpy.ndarray, shape (n, 2)
        Reported minus true receiver position (white plus Gauss–Markov), m.
    """

    emit_time_s: float
    tag_id: int
    tag_position: np.ndarray
    tag_depth_m: float
    receiver_ids: np.ndarray
    receiver_positions: np.ndarray
    slant_range_m: np.ndarray
    arrival_time_s: np.ndarray
    detection_probability: np.ndarray
    detected: np.ndarray
    multipath: np.ndarray
    multipath_delay_s: np.ndarray
    toa_error_s: np.ndarray
    position_error_m: np.ndarray

