"""The live feed on real receiver links (issue 9): several CR-terminated records per datagram,
NUL padding, noise before '$', control traffic, memory-address gaps, unset clocks per receiver,
and the counters the run summary and the service status show."""

import asyncio
import functools
import json
import operator

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mpc_track.errors import MpcTrackError, ParameterError
from mpc_track.models.acoustics import Detection
from mpc_track.services.geodesy import MissionOrigin
from mpc_track.services.tbr.feed import FeedStateError, ReceiverCounters, TbrFeed
from mpc_track.services.tbr.framing import ControlLine, RecordFramer, parse_control_line
from mpc_track.services.tbr.lines import TbrDetection
from mpc_track.services.tbr.receivers import TagDepths
from mpc_track.services.tbr.registry import ReceiverRegistry

ORIGIN = MissionOrigin(63.5, 10.2)
FAST = settings(max_examples=200, derandomize=True, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


def sealed(body: str) -> str:
    return f"${body}*{functools.reduce(operator.xor, body.encode(), 0):02X}"


def native(serial="00077", unix=1700000000, ms=17, tag=7, data=3, address=512,
           fix="63.502058,10.209054") -> str:
    line = f"${serial},{unix},{ms:03d},S256,{tag},{data},41,69,{address}"
    return line + ("," + fix if fix else "")


FORWARDER = sealed("TBR,000123,1700000000,017,S256,7,3,41,512,6330.12345,N,01012.54321,E,"
                   "2,11,1.1,")
SENSOR = "$00077,1700000100,TBR Sensor,280,3,8,69,513"


def registry(**kwargs) -> ReceiverRegistry:
    return ReceiverRegistry({"00077": 0, "000123": 1, "00042": 2}, ORIGIN, **kwargs)


# --- 2, 3. framing ---------------------------------------------------------------------------

def test_a_datagram_with_two_cr_terminated_records_gives_both_detections():
    feed = TbrFeed()
    feed.feed_datagram(f"{native(ms=17)}\r{native(ms=18, address=513)}\r".encode())
    got = [feed.queue.get_nowait() for _ in range(feed.queue.qsize())]
    assert [g.ms for g in got] == [17, 18]
    assert feed.counters.accepted == 2 and not feed.counters.refused


@pytest.mark.parametrize("data, n_records", [
    (b"$A\r$B\r", 2), (b"$A\r\n$B\r\n", 2), (b"$A\n$B", 2), (b"$A\r\r\n\n$B\x00\x00\x00", 2),
    (b"\x00\x00$A\r\x00$B\r\x00\x00", 2), (b"$A", 1), (b"\r\n", 0), (b"\x00" * 8, 0),
])
def test_records_split_on_cr_lf_or_crlf_and_nuls_are_skipped(data, n_records):
    framer = RecordFramer()
    records = framer.push(data, final=True)
    assert len(records) == n_records
    assert all(r in (b"$A", b"$B") for r in records)
    assert framer.skipped_nul_bytes == data.count(b"\x00")


def test_bytes_before_the_dollar_are_discarded_and_counted_not_refused():
    feed = TbrFeed()
    noise = b"\x7f~#"                                 # line noise before the record
    feed.feed_datagram(noise + native().encode() + b"\r" + b"\x00" + FORWARDER.encode() + b"\r\n")
    assert feed.queue.qsize() == 2 and not feed.counters.refused
    assert feed.counters.skipped_junk_bytes == len(noise)
    assert feed.counters.skipped_nul_bytes == 1


def test_a_serial_stream_cut_anywhere_gives_the_records_of_one_datagram():
    data = (b"\x00" + native().encode() + b"\r" + b"ack01\r" + b"xx" + SENSOR.encode()
            + b"\r\n" + FORWARDER.encode() + b"\r")
    whole = RecordFramer().push(data, final=True)
    assert len(whole) == 4 and isinstance(whole[1], ControlLine)
    for cut in range(len(data) + 1):
        framer = RecordFramer()
        got = framer.push(data[:cut]) + framer.push(data[cut:])
        assert got == whole, cut
        assert (framer.skipped_nul_bytes, framer.skipped_junk_bytes) == (1, 2)


def test_an_unterminated_stream_tail_is_bounded():
    framer = RecordFramer(max_record_bytes=16)
    assert framer.push(b"$" + b"9" * 40) == [b"$" + b"9" * 40]
    with pytest.raises(ParameterError):
        RecordFramer(max_record_bytes=0)


# --- 9. control lines ------------------------------------------------------------------------

@pytest.mark.parametrize("text, kind, serial", [
    ("ack01", "sync_ack", None), ("ack02", "sync_ack", None), (" ack03 ", "sync_ack", None),
    ("SN=000123 ><>", "serial_reply", "000123"), ("SN=1000042", "serial_reply", "1000042"),
    ("(+)", "command_echo", None), ("(+)7", "command_echo", None),
    ("(L)", "command_echo", None),
])
def test_control_lines_are_recognised(text, kind, serial):
    line = parse_control_line(text)
    assert line == ControlLine(kind, text.strip(), serial)
    assert parse_control_line(text.encode()) == line


@pytest.mark.parametrize("text", ["ack1", "ACK01x", "SN=", "SN=12a", "()", native(), "$ack01",
                                  b"\xffack01"])
def test_other_text_is_not_a_control_line(text):
    assert parse_control_line(text) is None


def test_control_lines_are_counted_as_control_and_sync_acks_surfaced():
    seen = []
    feed = TbrFeed(on_control=lambda line, addr: seen.append((line.kind, addr)))
    feed.feed_datagram(b"ack01\rack02\r\nSN=000123 ><>\r(+)5\r" + native().encode() + b"\r",
                       addr=("10.0.0.7", 5000))
    feed.feed_datagram(b"ack03\r")
    c = feed.counters
    assert dict(c.control) == {"sync_ack": 3, "serial_reply": 1, "command_echo": 1}
    assert dict(c.sync_acks) == {"ack01": 1, "ack02": 1, "ack03": 1}
    assert c.last_sync_ack == "ack03"
    assert not c.refused and c.accepted == 1
    assert seen[0] == ("sync_ack", ("10.0.0.7", 5000)) and len(seen) == 5


def test_a_failing_control_callback_does_not_stop_the_feed():
    def broken(line, addr):
        raise KeyError("bug in the caller")

    feed = TbrFeed(on_control=broken)
    feed.feed_datagram(b"ack01\r" + native().encode())
    assert feed.counters.control["sync_ack"] == 1 and feed.queue.qsize() == 1


# --- 10. memory-address gaps -----------------------------------------------------------------

def test_memory_address_gaps_are_counted_per_receiver_with_a_loss_rate():
    feed = TbrFeed()
    for address in (100, 101, 104, 105, 105, 109):     # 102, 103 and 106..108 lost; 105 twice
        feed.feed_datagram(native(address=address).encode())
    feed.feed_datagram(native(serial="00042", address=7).encode())
    feed.feed_datagram(b"$00077,1700000200,TBR Sensor,280,3,8,69,110\r")  # sensors share them
    feed.feed_datagram(native(address=3).encode())                       # the log restarted
    r = feed.counters.receivers["00077"]
    assert (r.address_gaps, r.lost_lines, r.duplicates, r.address_resets) == (2, 5, 1, 1)
    received = 7                               # 100 101 104 105 109 110 3 (the duplicate aside)
    assert r.loss_rate == pytest.approx(5 / (received + 5))
    assert feed.counters.receivers["00042"].loss_rate == 0.0
    old = ReceiverCounters()
    old.note_address(None)                     # firmware 1.0.2: nothing to count
    assert old.addressed_lines == 0 and old.loss_rate == 0.0


# --- 5. clock not set, per receiver ----------------------------------------------------------

def test_an_unset_clock_refuses_detections_keeps_sensor_lines_and_is_reported_per_receiver():
    feed = TbrFeed(registry=registry())
    feed.feed_datagram(b"$00077,0000002185,897,S256,7,3,41,69,512\r"
                       b"$00077,0000002190,TBR Sensor,280,3,8,69,513\r"
                       + native(serial="00042", address=40).encode() + b"\r")
    c = feed.counters
    assert c.refused == {"clock_not_set": 1}
    assert c.receivers["00077"].refused == {"clock_not_set": 1}
    assert c.receivers["00077"].sensor_lines == 1 and feed.sensors["00077"].unix_s == 2190
    assert c.as_dict()["clock_not_set"] == ["00077"]
    assert feed.queue.get_nowait().receiver_id == 2
    feed.feed_datagram(native(address=514).encode())          # synchronised: accepted again
    assert c.as_dict()["clock_not_set"] == [] and feed.queue.get_nowait().receiver_id == 0


# --- the registry in the feed: everything judged, counted per receiver -----------------------

def test_with_a_registry_the_feed_queues_checked_detections_and_counts_each_refusal():
    feed = TbrFeed(registry=registry(id_only_depth=TagDepths(default_m=6.0)))
    lines = [
        native(),                                                # accepted
        FORWARDER,                                               # accepted (receiver 1)
        "$1000042,1700000000,017,R64K,1023,,24,69,9,63.502058,10.209054",  # 7-digit, ID-only
        native(serial="00099"),                                  # unknown receiver
        native(address=513, fix="61.234567,1"),                  # a cut line
        native(serial="00042", address=10, fix=""),              # no fix, no telemetry
        "$00042,1700000000,017,S256,7,3,41,69",                  # firmware 1.0.2, no fix
    ]
    feed.feed_datagram("\r".join(lines).encode())
    got = [feed.queue.get_nowait() for _ in range(feed.queue.qsize())]
    assert all(isinstance(g, Detection) for g in got)
    assert [g.receiver_id for g in got] == [0, 1, 2]
    assert got[2].depth_m == 6.0 and got[0].depth_m == pytest.approx(0.3)
    c = feed.counters
    assert c.refused == {"unknown_receiver": 1, "implausible_position": 1, "no_position": 2}
    assert c.receivers["00077"].refused == {"implausible_position": 1}
    assert c.receivers["00099"].refused == {"unknown_receiver": 1}
    assert c.receivers["00042"].detections == 1 and c.accepted == 3


def test_a_bad_telemetry_lookup_is_counted_not_fatal():
    feed = TbrFeed(registry=registry(boat_position=lambda rid, t: "nowhere"))
    feed.feed_datagram(native(fix="").encode() + b"\r" + SENSOR.encode())
    assert feed.counters.refused == {"bad_config": 1} and feed.counters.accepted == 1


def test_the_counters_are_one_json_document():
    feed = TbrFeed(registry=registry())
    feed.feed_datagram(b"\x00~" + native().encode() + b"\rack01\r$00077,1,TBR Sensor\r")
    feed.feed_datagram(native(address=520).encode())
    doc = json.loads(json.dumps(feed.counters.as_dict()))
    assert doc["accepted"] == 2 and doc["refused"] == {"field_count": 1}
    assert doc["control"] == {"sync_ack": 1} and doc["last_sync_ack"] == "ack01"
    assert (doc["skipped_junk_bytes"], doc["skipped_nul_bytes"]) == (1, 1)
    r = doc["receivers"]["00077"]
    assert (r["address_gaps"], r["lost_lines"]) == (1, 7)
    assert r["loss_rate"] == pytest.approx(7 / 9)
    assert set(r) >= {"lines", "detections", "refused", "clock_not_set", "address_resets"}


def test_starting_twice_is_a_project_error_and_registry_type_is_checked():
    async def run():
        async with TbrFeed() as feed:
            await feed.start("127.0.0.1", 0)
            with pytest.raises(FeedStateError) as err:
                await feed.start("127.0.0.1", 0)
            assert isinstance(err.value, MpcTrackError)
    asyncio.run(run())
    with pytest.raises(ParameterError):
        TbrFeed(registry={"00077": 0})


async def test_udp_loopback_with_real_link_traffic():
    datagrams = [
        f"{native(ms=1)}\r{native(ms=2, address=513)}\r".encode(),      # two records, CR
        b"\x00\x00" + FORWARDER.encode() + b"\r\n\x00\x00",             # NUL padding
        b"ack01\r",
        b"\xfe\xff" + native(serial="00042", address=3).encode() + b"\r",  # noise before '$'
    ]
    loop = asyncio.get_running_loop()
    async with TbrFeed(registry=registry()) as feed:
        address = await feed.start("127.0.0.1", 0)
        # an asyncio UDP client, as a forwarder written with asyncio would send
        transport, _ = await loop.create_datagram_endpoint(asyncio.DatagramProtocol,
                                                           remote_addr=address)
        try:
            for data in datagrams:
                transport.sendto(data)
            got = await asyncio.wait_for(asyncio.gather(*(feed.queue.get() for _ in range(4))),
                                         timeout=5.0)
        finally:
            transport.close()
    assert [g.receiver_id for g in got] == [0, 0, 1, 2]
    assert [round(g.toa_s % 1, 3) for g in got[:2]] == [0.001, 0.002]
    c = feed.counters
    assert not c.refused and c.skipped_nul_bytes == 4 and c.skipped_junk_bytes == 2
    np.testing.assert_allclose(got[0].receiver_position, ORIGIN.to_enu(63.502058, 10.209054))


# --- fuzzing: the feed never stops -----------------------------------------------------------

_PIECES = st.sampled_from([b"\r", b"\n", b"\r\n", b"\x00", b"$", b",", b"*", b"ack01",
                           b"SN=1", b"(+)", b"\xff", native().encode(), FORWARDER.encode(),
                           SENSOR.encode(), b"TBR Sensor", b"0000002185", b"R64K"])


@FAST
@given(st.lists(st.one_of(_PIECES, st.binary(max_size=12)), max_size=12), st.booleans())
def test_random_link_bytes_never_stop_the_feed(pieces, as_stream):
    feed = TbrFeed(maxsize=4, registry=registry(id_only_depth=TagDepths(default_m=3.0)))
    data = b"".join(pieces)
    (feed.feed_stream if as_stream else feed.feed_datagram)(data)
    json.dumps(feed.counters.as_dict())
    before = feed.counters.accepted
    feed.feed_datagram(b"\r" + SENSOR.encode() + b"\r")   # the feed still takes a good line
    assert feed.counters.accepted == before + 1


def test_without_a_registry_the_queue_holds_parsed_lines():
    feed = TbrFeed()
    feed.feed_datagram(FORWARDER.encode())
    assert isinstance(feed.queue.get_nowait(), TbrDetection)
