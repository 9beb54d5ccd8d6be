"""MAVLink 2 signing settings: the key from a passphrase, and which unsigned messages pass.

pymavlink does the signing and the checking (``MAVLink.signing``); this module only prepares
its state the way MAVProxy's ``signing setup`` does, so a boat configured with MAVProxy and the
link agree on the key.
"""

from __future__ import annotations

import contextlib
import hashlib
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mpc_track.services.mavlink.errors import LinkSpecError

__all__ = ["ALLOWED_UNSIGNED", "key_from_passphrase", "new_signing_state", "replay_table_guard",
           "signing_timestamp_now"]

# SiK telemetry radios inject these unsigned (they hold no key); ArduPilot accepts them unsigned
# too. Nothing that moves a boat is among them.
ALLOWED_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})

_SIGNING_EPOCH_UNIX_S = 1420070400  # MAVLink signing timestamps count from 2015-01-01 00:00 UTC


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte signing key: SHA-256 of the passphrase's UTF-8 bytes (MAVProxy's rule)."""
    if not isinstance(passphrase, str) or not passphrase:
        raise LinkSpecError("the signing passphrase must be a non-empty string")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def signing_timestamp_now() -> int:
    """The current signing timestamp: 10 µs units since 2015-01-01 UTC, from the wall clock."""
    return int((max(time.time(), _SIGNING_EPOCH_UNIX_S) - _SIGNING_EPOCH_UNIX_S) * 100_000)


def _accept_unsigned(_mav, msg_id: int) -> bool:
    return msg_id in ALLOWED_UNSIGNED


def new_signing_state(key: bytes | None, link_id: int = 0) -> mavlink.MAVLinkSigning:
    """A pymavlink signing state for the whole link (shared by its packer and every parser).

    Sharing one state means one outgoing timestamp, one replay table over all connections and
    link-wide counters (``reject_count``: unsigned or wrongly signed messages dropped,
    ``badsig_count``: wrong signatures). ``key`` None gives a state that neither signs nor
    checks.
    """
    state = mavlink.MAVLinkSigning()
    if key is None:
        return state
    if len(key) != 32:
        raise LinkSpecError(f"a MAVLink signing key has 32 bytes, got {len(key)}")
    if not 0 <= link_id <= 255:
        raise LinkSpecError(f"the signing link id must be in 0..255, got {link_id}")
    state.secret_key = bytes(key)
    state.sign_outgoing = True
    state.link_id = link_id
    state.timestamp = signing_timestamp_now()
    # Always a callback: without one pymavlink drops unsigned messages without counting them.
    state.allow_unsigned_callback = _accept_unsigned
    return state


@contextlib.contextmanager
def replay_table_guard(state: mavlink.MAVLinkSigning):
    """Parse inside this block: a bad signature seen in it leaves the replay table as it was.

    pymavlink records a stream's timestamp before it checks the signature, so one forged packet
    with a far-future timestamp would lock the real sender out as "old" until the clock got
    there. Wrap the parsing of each datagram or read: if the block saw a bad signature, the
    table of (link id, sysid, compid) → last timestamp is put back.
    """
    if state.secret_key is None:
        yield
        return
    before, bad_before = dict(state.stream_timestamps), state.badsig_count
    try:
        yield
    finally:
        if state.badsig_count != bad_before:
            state.stream_timestamps.clear()
            state.stream_timestamps.update(before)
