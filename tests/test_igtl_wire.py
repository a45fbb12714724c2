"""The OpenIGTLink wire layer against independent computations: a bit-by-bit CRC-64/ECMA-182,
byte layouts packed by hand with ``struct`` from the protocol's tables, pyigtl's packer and CRC
when it is installed, and real loopback sockets for the link."""

from __future__ import annotations

import math
import socket
import struct
import threading
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from needle_ompl.live import crc64 as crc
from needle_ompl.live.codec import decode, encode, split_v2
from needle_ompl.live.connection import Backoff, connect, listen, parse_address
from needle_ompl.live.header import (
    HEADER_SIZE,
    WireError,
    join_timestamp,
    pack_header,
    parse_header,
    split_timestamp,
)
from needle_ompl.live.inbox import Inbox
from needle_ompl.live.messages import (
    Attribute,
    GetRequest,
    PointElement,
    Points,
    PolyData,
    Status,
    String,
    Transform,
)
from needle_ompl.live.stream import StreamDecoder

ECMA = 0x42F0E1EBA9EA3693


def crc_bitwise(data: bytes) -> int:
    """CRC-64/ECMA-182 by polynomial long division, one bit at a time (no tables)."""
    r = 0
    for byte in data:
        for i in range(7, -1, -1):
            feedback = ((r >> 63) & 1) ^ ((byte >> i) & 1)
            r = (r << 1) & 0xFFFFFFFFFFFFFFFF
            if feedback:
                r ^= ECMA
    return r


def rigid(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    m[:3, 3] = rng.uniform(-150.0, 150.0, 3)
    return m


def frame(message, timestamp: float = 1.0) -> tuple:
    raw = encode(message, timestamp)
    return parse_header(raw[:HEADER_SIZE]), raw[HEADER_SIZE:]


# -- CRC -------------------------------------------------------------------------------------------
def test_crc_matches_the_catalogue_check_value_and_bitwise_division():
    assert crc_bitwise(b"123456789") == 0x6C40DF5F0B497347  # CRC-64/ECMA-182 catalogue "check"
    rng = np.random.default_rng(1)
    for n in (0, 1, 7, 31, 32, 48, 511, 512, 513, 1024, 1500, 4902):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        expected = crc_bitwise(data)
        assert crc.crc64_table(data) == expected, n
        assert crc.crc64_vector(data) == expected, n
        assert crc.crc64(data) == expected, n


def test_crc_matches_pyigtl():
    messages = pytest.importorskip("pyigtl.messages")
    rng = np.random.default_rng(2)
    for n in (0, 48, 600, 4902):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert crc.crc64(data) == messages.CRC64(data)


def test_a_5_kb_polydata_body_checks_well_under_a_millisecond():
    points = np.random.default_rng(3).uniform(-100, 100, (400, 3))
    body = PolyData("PlannedPath", points, (tuple(range(400)),)).pack_body()
    assert 4900 < len(body) < 6600
    crc.crc64(body)
    times = []
    for _ in range(30):
        t = time.perf_counter()
        crc.crc64(body)
        times.append(time.perf_counter() - t)
    assert np.median(times) < 0.5e-3


# -- header and time stamps ------------------------------------------------------------------------
def test_header_layout_is_the_protocol_table():
    raw = pack_header("TRANSFORM", "NeedleTip", 1700000000.5, 48, 0x0123456789ABCDEF)
    expected = (struct.pack(">H", 1) + b"TRANSFORM".ljust(12, b"\0") + b"NeedleTip".ljust(20, b"\0")
                + struct.pack(">II", 1700000000, 1 << 31) + struct.pack(">Q", 48)
                + bytes.fromhex("0123456789abcdef"))
    assert raw == expected and len(raw) == HEADER_SIZE == 58
    h = parse_header(raw)
    assert (h.version, h.type, h.device, h.timestamp, h.body_size, h.crc) == (
        1, "TRANSFORM", "NeedleTip", 1700000000.5, 48, 0x0123456789ABCDEF)


def test_timestamps_split_into_seconds_and_binary_fraction():
    assert split_timestamp(1.25) == (1, 1 << 30)
    assert split_timestamp(0.0) == (0, 0)
    assert split_timestamp(5.0 - 2.0 ** -40) == (5, 0)  # rounds up into the next second
    for t in (1700000000.123456, 1797864794.054080721, 12.999999):
        s, f = split_timestamp(t)
        assert abs(join_timestamp(s, f) - t) <= 2.0 ** -32 + 4e-7
    for bad in (-1.0, math.nan, 2.0 ** 32):
        with pytest.raises(WireError):
            split_timestamp(bad)


def test_names_longer_than_their_fields_are_refused():
    with pytest.raises(WireError, match="device name"):
        pack_header("STRING", "D" * 21, 0.0, 0, 0)
    with pytest.raises(WireError, match="message type"):
        pack_header("GET_TRANSFORM", "D", 0.0, 0, 0)


# -- bodies ----------------------------------------------------------------------------------------
def test_transform_body_is_rotation_columns_then_translation():
    m = rigid(4)
    header, body = frame(Transform("NeedleTip", m))
    values = struct.unpack(">12f", body)
    R, t = m[:3, :3], m[:3, 3]
    expected = [R[0, 0], R[1, 0], R[2, 0], R[0, 1], R[1, 1], R[2, 1], R[0, 2], R[1, 2], R[2, 2], *t]
    assert np.array_equal(values, np.float32(expected))
    assert header.crc == crc_bitwise(body) and header.body_size == 48
    back = decode(header, body).message
    assert isinstance(back, Transform) and back.device == "NeedleTip" and back.timestamp == 1.0
    assert np.array_equal(back.matrix, m.astype(np.float32).astype(float))
    assert not back.matrix.flags.writeable


def test_string_bodies_in_ascii_and_utf8():
    header, body = frame(String("NeedleCommand", '{"seq": 3}'))
    assert body == struct.pack(">HH", 3, 10) + b'{"seq": 3}'
    assert decode(header, body).message == String("NeedleCommand", '{"seq": 3}', 1.0, 3)
    text = "Nadel: 5 µm"
    header, body = frame(String("Note", text))
    assert body[:4] == struct.pack(">HH", 106, len(text.encode())) and body[4:] == text.encode()
    assert decode(header, body).message.text == text
    with pytest.raises(WireError, match="not US-ASCII"):
        String("Note", text, encoding=3).pack_body()


def test_point_elements_are_136_bytes_each():
    points = (PointElement("T1", (1.5, -2.25, 30.0), "Target", (255, 0, 0, 255), 2.5, "Scene"),
              PointElement("T2", (0.1, 0.2, 0.3)))
    header, body = frame(Points("Target", points))
    assert len(body) == 272
    assert body[:136] == (b"T1".ljust(64, b"\0") + b"Target".ljust(32, b"\0") + bytes([255, 0, 0, 255])
                          + struct.pack(">4f", 1.5, -2.25, 30.0, 2.5) + b"Scene".ljust(20, b"\0"))
    back = decode(header, body).message.points
    assert back[0] == points[0]
    assert back[1].name == "T2" and np.allclose(back[1].position, (0.1, 0.2, 0.3), atol=1e-7)


def test_status_body():
    status = Status("NeedleStatus", 1, "running", subcode=-7, error_name="OK")
    header, body = frame(status)
    assert body == struct.pack(">Hq", 1, -7) + b"OK".ljust(20, b"\0") + b"running\0"
    assert decode(header, body).message == Status("NeedleStatus", 1, "running", -7, "OK", 1.0)


def test_polydata_body_with_a_line_and_a_point_scalar():
    pts = np.array([[0, 0, 0], [1, 2, 3.5], [2.25, 4, 7]])
    depth = Attribute("Depth", [0.0, 4.0, 8.5])
    header, body = frame(PolyData("PlannedPath", pts, ((0, 1, 2),), attributes=(depth,)))
    expected = (struct.pack(">10I", 3, 0, 0, 1, 16, 0, 0, 0, 0, 1) + np.float32(pts).byteswap().tobytes()
                + struct.pack(">4I", 3, 0, 1, 2) + struct.pack(">BBI", 0, 1, 3) + b"Depth\0"
                + struct.pack(">3f", 0.0, 4.0, 8.5))
    assert body == expected  # "Depth\0" is 6 bytes: even, no padding
    back = decode(header, body).message
    assert np.array_equal(back.points, pts) and back.lines == ((0, 1, 2),) and back.vertices == ()
    assert back.attributes[0].name == "Depth" and back.attributes[0].kind == 0
    assert np.array_equal(back.attributes[0].data, [[0.0], [4.0], [8.5]])
    odd = PolyData("P", pts, attributes=(Attribute("Dep", [1, 2, 3]), Attribute("n", np.eye(3), 2)))
    raw = odd.pack_body()
    assert b"Dep\0n\0" in raw  # 6 name bytes
    odd2 = PolyData("P", pts, attributes=(Attribute("Ab", [1, 2, 3]),))
    assert b"Ab\0\0" in odd2.pack_body()  # 3 name bytes padded to 4
    again = decode(*frame(odd2)).message
    assert again.attributes[0].name == "Ab" and np.array_equal(again.attributes[0].data.ravel(), [1, 2, 3])


def test_polydata_matches_pyigtl_for_points_and_lines():
    pyigtl = pytest.importorskip("pyigtl")
    pts = np.random.default_rng(5).uniform(-50, 50, (30, 3)).astype(np.float32).astype(float)
    theirs = pyigtl.PolyDataMessage(points=pts, lines=[30, *range(30)], device_name="PlannedPath")
    theirs.timestamp = 0.0
    theirs = theirs.pack()
    ours = encode(PolyData("PlannedPath", pts, (tuple(range(30)),)), 0.0)
    assert ours == theirs


def test_get_requests_have_empty_bodies():
    header, body = frame(GetRequest("Client", "POLYDATA"))
    assert header.type == "GET_POLYDATA" and body == b"" and header.crc == 0
    assert decode(header, body).message == GetRequest("Client", "POLYDATA", 1.0)


def test_version_2_bodies_are_read_with_their_metadata():
    content = Transform("Tip", rigid(6)).pack_body()
    key, value = b"Unit", "millimètre".encode()
    index = struct.pack(">H", 1) + struct.pack(">HHI", len(key), 106, len(value))
    body = struct.pack(">HHII", 12, len(index), len(key) + len(value), 77) + content + index + key + value
    header = parse_header(pack_header("TRANSFORM", "Tip", 2.0, len(body), crc_bitwise(body), version=2))
    got = decode(header, body)
    assert got.metadata == {"Unit": "millimètre"} and got.message_id == 77
    assert np.array_equal(got.message.matrix, Transform.unpack_body("Tip", 0, content).matrix)
    assert split_v2(struct.pack(">HHII", 12, 0, 0, 5) + b"abc") == (b"abc", {}, 5)


def test_version_2_messages_packed_by_pyigtl():
    pyigtl = pytest.importorskip("pyigtl")
    msg = pyigtl.StringMessage("hello", device_name="Note")
    msg.header_version = 2
    msg.metadata = {"Origin": "Slicer", "Seq": "4"}
    raw = msg.pack()
    got = decode(parse_header(raw[:HEADER_SIZE]), raw[HEADER_SIZE:])
    assert got.header.version == 2 and got.message.text == "hello" and got.metadata == msg.metadata


@pytest.mark.parametrize(("cut", "reason"), [
    (lambda h, b: (h, b[:-4]), "truncated"),
    (lambda h, b: (h[:50] + bytes(8), b), "crc"),
])
def test_decode_names_what_is_wrong(cut, reason):
    header, body = frame(Transform("Tip", np.eye(4)))
    raw_header, body = cut(encode(Transform("Tip", np.eye(4)), 1.0)[:HEADER_SIZE], body)
    with pytest.raises(WireError) as info:
        decode(parse_header(raw_header), body)
    assert info.value.reason == reason


def test_wrong_body_sizes_and_unknown_types_are_named():
    def message(type_name: str, body: bytes) -> tuple:
        return parse_header(pack_header(type_name, "Dev", 0.0, len(body), crc_bitwise(body))), body
    cases = {"TRANSFORM": bytes(44), "POINT": bytes(135), "STATUS": bytes(29), "GET_POLYDATA": b"x",
             "STRING": struct.pack(">HH", 3, 9) + b"short", "POLYDATA": struct.pack(">10I", 5, *[0] * 9)}
    for type_name, body in cases.items():
        with pytest.raises(WireError, match=type_name.split("_")[0]) as info:
            decode(*message(type_name, body))
        assert info.value.reason == "body_size", type_name
    with pytest.raises(WireError, match="unknown message type 'IMAGE'") as info:
        decode(*message("IMAGE", bytes(10)))
    assert info.value.reason == "unknown_type"


# -- stream ----------------------------------------------------------------------------------------
def _bad_crc(message) -> bytes:
    raw = bytearray(encode(message, 1.0))
    raw[57] ^= 0x01
    return bytes(raw)


def _wrong_size() -> bytes:
    body = bytes(40)  # a TRANSFORM must be 48 bytes
    return pack_header("TRANSFORM", "Tip", 1.0, len(body), crc_bitwise(body)) + body


def _unknown_type() -> bytes:
    body = bytes(range(100))
    return pack_header("NDARRAY", "Tip", 1.0, len(body), crc_bitwise(body)) + body


def test_the_stream_skips_malformed_messages_and_decodes_the_next():
    good = [Transform("Tip", rigid(i)) for i in range(4)]
    stream = (encode(good[0], 1.0) + _bad_crc(good[1]) + encode(good[1], 2.0) + _wrong_size()
              + encode(good[2], 3.0) + _unknown_type() + encode(String("Other", "x"), 4.0)
              + encode(good[3], 5.0))
    for step in (len(stream), 1, 7, 61):  # whole, byte by byte, and odd cuts
        decoder = StreamDecoder(devices={"Tip"})
        out = []
        for i in range(0, len(stream), step):
            out += decoder.feed(stream[i:i + step])
        assert [r.header.timestamp for r in out] == [1.0, 2.0, 3.0, 5.0]
        for r, m in zip(out, good, strict=True):
            assert np.array_equal(r.message.matrix, m.matrix.astype(np.float32).astype(float))
        assert decoder.skipped == {"crc": 1, "body_size": 1, "unknown_type": 1, "unknown_device": 1}
        assert decoder.pending == 0 and decoder.decoded == 4


def test_an_absurd_body_size_means_the_stream_is_out_of_step():
    decoder = StreamDecoder(max_body=1000)
    out = decoder.feed(encode(String("S", "before"), 0.0) + pack_header("TRANSFORM", "Tip", 0.0, 10**6, 0))
    assert [r.message.text for r in out] == ["before"] and "out of step" in decoder.out_of_step
    assert decoder.feed(encode(String("S", "after"), 0.0)) == [] and decoder.skipped == {"header": 1}
    partial = StreamDecoder()
    partial.feed(encode(String("S", "half"), 0.0)[:62])
    partial.close()
    assert partial.skipped == {"truncated": 1}


# -- inbox -----------------------------------------------------------------------------------------
def _received(device: str, t: float):
    return decode(*frame(Transform(device, np.eye(4)), t))


def test_latest_wins_keeps_one_reading_per_tracker_device():
    inbox = Inbox(latest={"Tip"}, maxlen=3)
    for t in (1.0, 2.0, 3.0):
        inbox.put(_received("Tip", t))
    inbox.put(_received("Cmd", 4.0))
    inbox.put(_received("Tip", 5.0))
    assert inbox.superseded == 3
    assert [inbox.get(0).header.timestamp for _ in range(2)] == [4.0, 5.0] and inbox.get(0) is None
    for t in range(5):
        inbox.put(_received("Cmd", float(t)))
    assert inbox.overflowed == 2 and [inbox.get(0).header.timestamp for _ in range(3)] == [2.0, 3.0, 4.0]


def test_a_waiting_reader_wakes_when_a_message_is_put():
    inbox = Inbox()
    threading.Timer(0.1, lambda: inbox.put(_received("Tip", 1.0))).start()
    t = time.monotonic()
    assert inbox.get(5.0).header.timestamp == 1.0
    assert 0.09 < time.monotonic() - t < 4.0  # woken by the put, not by the timeout


# -- link over loopback ----------------------------------------------------------------------------
def test_a_client_and_a_server_exchange_messages_both_ways():
    with listen(0) as server, connect("127.0.0.1", server.port) as client:
        assert client.wait_connected(5.0) and server.wait_connected(5.0)
        m = rigid(7)
        assert client.send(Transform("Tip", m), String("Cmd", "go"), timestamp=10.0)
        a, b = server.receive(2.0), server.receive(2.0)
        assert np.allclose(a.message.matrix, m, atol=1e-4) and b.message.text == "go"
        assert a.header.timestamp == 10.0 and a.received_at > 0 and a.monotonic > 0
        assert server.send(Status("NeedleStatus", 1, "ok"))
        assert client.receive(2.0).message.text == "ok"
        assert client.stats().sent == 2 and server.stats().received == 2


def test_receive_waits_without_spinning():
    with listen(0) as server, connect("127.0.0.1", server.port) as client:
        assert client.wait_connected(5.0)
        cpu, wall = time.process_time(), time.monotonic()
        assert server.receive(0.5) is None
        assert time.monotonic() - wall >= 0.5
        assert time.process_time() - cpu < 0.1


def test_the_server_skips_malformed_input_from_a_raw_socket():
    with listen(0, devices={"Tip"}) as server:
        with socket.create_connection(("127.0.0.1", server.port)) as raw:
            raw.sendall(_bad_crc(Transform("Tip", rigid(1))) + _wrong_size() + _unknown_type()
                        + encode(Transform("Ghost", np.eye(4)), 1.0)
                        + encode(Transform("Tip", rigid(2)), 2.0))
            got = server.receive(5.0)
        assert got.header.timestamp == 2.0 and server.receive(0.05) is None
        assert server.stats().skipped == {"crc": 1, "body_size": 1, "unknown_type": 1, "unknown_device": 1}
        # the next client is served after the first left
        with socket.create_connection(("127.0.0.1", server.port)) as raw:
            raw.sendall(encode(String("Tip", "again"), 3.0))
            assert server.receive(5.0).message.text == "again"
        assert server.stats().connects == 2


def test_a_stream_out_of_step_drops_the_connection_and_the_next_client_is_served():
    with listen(0) as server:
        with socket.create_connection(("127.0.0.1", server.port)) as raw:
            raw.sendall(encode(String("Tip", "first"), 1.0)
                        + pack_header("TRANSFORM", "Tip", 0.0, 1 << 40, 0))
            assert server.receive(5.0).message.text == "first"
            raw.settimeout(5.0)
            assert raw.recv(10) == b""  # the server hung up
        assert server.stats().skipped == {"header": 1}
        with socket.create_connection(("127.0.0.1", server.port)) as raw:
            raw.sendall(encode(String("Tip", "second"), 2.0))
            assert server.receive(5.0).message.text == "second"


def test_a_client_reconnects_with_backoff_and_never_sends_while_down():
    probe = socket.create_server(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nobody listens on port now
    client = connect("127.0.0.1", port, backoff=Backoff(0.02, 2.0, 0.1), connect_timeout=1.0)
    try:
        assert not client.wait_connected(0.2)
        assert client.send(String("Cmd", "stale")) is False and client.stats().unsent == 1
        with listen(port) as server:
            assert client.wait_connected(5.0) and server.wait_connected(5.0)
            assert client.send(String("Cmd", "fresh"))
            assert server.receive(2.0).message.text == "fresh" and server.receive(0.05) is None
        t = time.monotonic()
        while client.connected and time.monotonic() - t < 5.0:
            time.sleep(0.01)
        assert not client.connected
        with listen(port) as server:
            assert server.wait_connected(5.0) and client.wait_connected(5.0)
            assert client.send(String("Cmd", "after")) and server.receive(2.0).message.text == "after"
        assert client.stats().connects >= 2 and client.stats().disconnects >= 1
    finally:
        client.close()


def test_latest_reading_wins_over_the_socket():
    with listen(0, latest={"Tip"}) as server, connect("127.0.0.1", server.port) as client:
        assert client.wait_connected(5.0)
        for t in range(1, 51):
            client.send(Transform("Tip", np.eye(4)), timestamp=float(t))
        client.send(String("Cmd", "end"), timestamp=99.0)
        deadline = time.monotonic() + 5.0
        while server.stats().received < 51 and time.monotonic() < deadline:
            time.sleep(0.01)
        got = [server.receive(0.5) for _ in range(2)]
        assert [g.header.timestamp for g in got] == [50.0, 99.0]
        assert server.stats().superseded == 49


def test_parse_address():
    assert parse_address("localhost:18944") == ("localhost", 18944)
    assert parse_address("18944") == ("127.0.0.1", 18944)
    assert parse_address("[::1]:5") == ("::1", 5)
    for bad in ("host:", "host:port", "h:70000"):
        with pytest.raises(ValueError, match="HOST:PORT"):
            parse_address(bad)


