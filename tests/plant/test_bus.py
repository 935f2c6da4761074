"""The bus payload codec (golden header bytes, round trips, malformed input) and a live
loopback publisher/subscriber with sequence accounting."""
from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from appliances.common import bus
from appliances.common.events import EVENT_DTYPE

ROOT = Path(__file__).resolve().parents[2]


def _sample_arrays(schema: bus.Schema, rng: np.random.Generator) -> list[np.ndarray]:
    out = []
    for spec in schema.arrays:
        shape = (int(rng.integers(0, 5)),) if spec.ndim == 1 else (3, 4)
        raw = rng.integers(0, 255, size=int(np.prod(shape)) * spec.dtype.itemsize, dtype=np.uint8)
        out.append(np.frombuffer(raw.tobytes(), spec.dtype).reshape(shape))
    return out


@pytest.mark.parametrize("key", sorted(bus.SCHEMAS))
def test_round_trip_every_schema(key: str) -> None:
    rng = np.random.default_rng(1)
    schema = bus.SCHEMAS[key]
    arrays = _sample_arrays(schema, rng)
    data = bus.encode(schema, arrays, seq=7, epoch=99, t_data_ns=123, t_sent_ns=456)
    msg = bus.decode(schema, data)
    assert (msg.seq, msg.epoch, msg.t_data_ns, msg.t_sent_ns) == (7, 99, 123, 456)
    for spec, a in zip(schema.arrays, arrays):
        assert msg[spec.name].tobytes() == a.tobytes()
        assert msg[spec.name].shape == a.shape


def test_header_layout_is_the_documented_one() -> None:
    ev = np.zeros(2, EVENT_DTYPE)
    data = bus.encode(bus.SCHEMAS[bus.Key.EVENTS], [ev], seq=5, epoch=1, t_data_ns=10, t_sent_ns=20)
    assert data[:4] == b"EPLC" and data[4] == 1 and data[5] == 1
    assert struct.unpack_from("<IQqqI", data, 8) == (1, 5, 10, 20, 2)
    assert struct.unpack_from("<I", data, 40) == (2,)
    assert len(data) == 44 + 2 * EVENT_DTYPE.itemsize


@pytest.mark.parametrize("mutate, msg", [
    (lambda b: b[:10], "shorter than the header"),
    (lambda b: b"XXXX" + b[4:], "bad magic"),
    (lambda b: b[:4] + b"\x02" + b[5:], "version"),
    (lambda b: b[:5] + b"\x03" + b[6:], "schema id"),
    (lambda b: b[:-1], "needs"),
    (lambda b: b + b"\x00", "trailing"),
])
def test_malformed_payloads_raise_payload_error(mutate, msg) -> None:
    schema = bus.SCHEMAS[bus.Key.EVENTS]
    good = bus.encode(schema, [np.zeros(3, EVENT_DTYPE)], seq=0)
    with pytest.raises(bus.PayloadError, match=msg):
        bus.decode(schema, mutate(good))


def _msg(seq: int, epoch: int = 1) -> bus.Message:
    return bus.Message(epoch, seq, 0, 0, {})


def test_stream_stats_count_gaps_reorders_and_restarts() -> None:
    st = bus.StreamStats()
    for s in (10, 11, 14, 13, 15):  # joins at 10, loses 12 and 13 ... then 13 arrives late
        st.observe(_msg(s), 0, False)
    assert (st.gaps, st.reorders, st.last_seq) == (2, 1, 15)
    st.observe(_msg(0, epoch=2), 0, False)
    st.observe(_msg(1, epoch=2), 0, False)
    assert (st.restarts, st.gaps, st.last_seq) == (1, 2, 1)


def test_endpoint_must_be_a_locator() -> None:
    with pytest.raises(ValueError, match="endpoint"):
        bus.make_config(listen=["127.0.0.1:7447"])


@pytest.mark.timeout(30)
def test_loopback_pub_sub_no_gap_and_malformed_counted(endpoint: str) -> None:
    a = bus.open_session(listen=[endpoint])
    b = bus.open_session(listen=[], connect=[endpoint])
    try:
        sub = bus.BusSubscriber(b, bus.Key.EVENTS, keep_latency=True)
        pub = bus.BusPublisher(a, bus.Key.EVENTS)
        deadline = time.monotonic() + 10
        while sub.stats.received == 0 and time.monotonic() < deadline:  # wait for the route
            pub.put([np.zeros(1, EVENT_DTYPE)])
            time.sleep(0.05)
        assert sub.stats.received > 0
        sub.drain()
        n0 = sub.stats.received
        for i in range(200):
            ev = np.zeros(i % 7, EVENT_DTYPE)
            ev["x"] = i
            pub.put([ev])
        a.put(bus.Key.EVENTS, b"garbage")
        deadline = time.monotonic() + 10
        while sub.stats.received < n0 + 200 and time.monotonic() < deadline:
            time.sleep(0.02)
        got = sub.drain()
        assert [len(m["events"]) for m in got] == [i % 7 for i in range(200)]
        assert sub.stats.gaps == 0 and sub.stats.reorders == 0
        time.sleep(0.2)
        assert sub.stats.malformed == 1
        assert all(0 <= lat < 5e9 for lat in sub.stats.latencies_ns)
    finally:
        b.close()
        a.close()


def test_record_publisher_encodes_what_bus_decodes() -> None:
    class Session:
        def declare_publisher(self, key, **kw):
            return None

    for key, fmt, fields, dtype in (
            (bus.Key.ANGLES, "<qdd", (123, 1.5, -0.25), bus.ANGLES_DTYPE),
            (bus.Key.OUTPUTS, "<qBB", (7, 0x30, 1), bus.OUTPUTS_DTYPE),
            (bus.Key.STO_WIRE, "<qBBB", (9, 1, 2, 0x0B), bus.STO_WIRE_DTYPE)):
        schema = bus.SCHEMAS[key]
        pub = bus.RecordPublisher(Session(), key, fmt)
        raw = pub.encode(*fields, t_data_ns=42)
        msg = bus.decode(schema, raw)
        rec = np.array([fields], dtype=dtype)
        assert msg.arrays[schema.arrays[0].name].tobytes() == rec.tobytes()
        assert (msg.t_data_ns, msg.seq, msg.epoch) == (42, 0, pub.epoch)
        ref = bus.encode(schema, [rec], seq=0, epoch=pub.epoch, t_data_ns=42,
                         t_sent_ns=msg.t_sent_ns)
        assert raw == ref
    with pytest.raises(ValueError, match="format"):
        bus.RecordPublisher(Session(), bus.Key.ANGLES, "<qd")


def test_payload_buffer_sends_the_bytes_of_encode() -> None:
    """What a producer writes into a PayloadBuffer goes out as encode() would have sent it:
    a short first array (events of one tick), a full one (truth), two arrays (a frame)."""
    rng = np.random.default_rng(3)
    ev_schema = bus.SCHEMAS[bus.Key.EVENTS]
    buf = bus.PayloadBuffer(ev_schema, [(50,)])
    raw = rng.integers(0, 255, 50 * EVENT_DTYPE.itemsize, dtype=np.uint8)
    buf.arrays[0][:] = np.frombuffer(raw.tobytes(), EVENT_DTYPE)
    for n in (0, 7, 50, 3, 50, None):  # short and full sends in any order
        out = buf.finish(n, seq=9, epoch=4, t_data_ns=11)
        n = 50 if n is None else n
        t_sent = bus.decode(ev_schema, out).t_sent_ns
        assert bytes(out) == bus.encode(ev_schema, [buf.arrays[0][:n]], seq=9, epoch=4,
                                        t_data_ns=11, t_sent_ns=t_sent)
    fr_schema = bus.SCHEMAS[bus.Key.FRAMES]
    fb = bus.PayloadBuffer(fr_schema, [(1,), (4, 6)])
    fb.arrays[0]["index"] = 5
    fb.arrays[1][:] = rng.integers(0, 255, (4, 6), dtype=np.uint8)
    out = fb.finish(None, seq=1, epoch=2, t_data_ns=3)
    msg = bus.decode(fr_schema, out)
    assert bytes(out) == bus.encode(fr_schema, [fb.arrays[0], fb.arrays[1]], seq=1, epoch=2,
                                    t_data_ns=3, t_sent_ns=msg.t_sent_ns)
    assert msg["image"].tobytes() == fb.arrays[1].tobytes() and msg["meta"]["index"][0] == 5
    with pytest.raises(ValueError, match="sent short"):
        fb.finish(0, seq=0, epoch=0, t_data_ns=0)
    with pytest.raises(ValueError, match="room for 50"):
        buf.finish(51, seq=0, epoch=0, t_data_ns=0)
    with pytest.raises(ValueError, match="shapes"):
        bus.PayloadBuffer(fr_schema, [(1,)])


@pytest.mark.timeout(60)
def test_publisher_knows_when_nobody_listens(endpoint: str) -> None:
    """BusPublisher.matching follows the subscribers of its key (the plant skips a stream nobody
    reads), and put_buffer reaches a subscriber with sequence numbers like put's."""
    a = bus.open_session(listen=[endpoint])
    b = bus.open_session(listen=[], connect=[endpoint])
    try:
        pub = bus.BusPublisher(a, bus.Key.LABELS)
        assert pub.matching is False
        sub = bus.BusSubscriber(b, bus.Key.LABELS)
        deadline = time.monotonic() + 20
        while not pub.matching and time.monotonic() < deadline:
            time.sleep(0.05)
        assert pub.matching
        buf = pub.buffer((16,))
        buf.arrays[0][:] = np.arange(16)
        while sub.stats.received == 0 and time.monotonic() < deadline:
            pub.put_buffer(buf, 3)
            time.sleep(0.05)
        sub.drain()
        n0 = sub.stats.received
        for n in range(10):
            pub.put_buffer(buf, n)
        while sub.stats.received < n0 + 10 and time.monotonic() < deadline:
            time.sleep(0.02)
        got = sub.drain()
        assert [m["labels"].tolist() for m in got] == [list(range(n)) for n in range(10)]
        assert sub.stats.gaps == 0
        sub.close()
        while pub.matching and time.monotonic() < deadline:
            time.sleep(0.05)
        assert pub.matching is False
        pub.close()
    finally:
        b.close()
        a.close()


@pytest.mark.timeout(60)
def test_subscribe_keeps_the_zenoh_threads_python_state(endpoint: str) -> None:
    """bus.subscribe's callbacks run on a thread state that stays (no 16 KiB frame stack mapped
    and unmapped per sample). zenoh's receiving threads live as long as the process, so the
    control (zenoh-python's own callback, a new thread state each sample) must come first, in a
    fresh process: tests/plant/tstate_probe.py."""
    out = subprocess.run([sys.executable, "-m", "tests.plant.tstate_probe", endpoint],
                         capture_output=True, text=True, timeout=50, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    seen = json.loads(out.stdout.splitlines()[-1])
    assert len(seen["plain"]) >= 30 and len(seen["kept"]) >= 30, seen
    assert not any(seen["plain"]), f"zenoh-python kept the thread state by itself: {seen}"
    # zenoh has two receiving threads: the first sample each one runs finds no mark, every
    # later one does
    assert sum(not s for s in seen["kept"]) <= 2, seen["kept"]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("runtime", [None, "()"], ids=["cell", "zenoh-default"])
def test_cell_sessions_run_zenoh_on_its_tx_thread(endpoint: str, runtime: str | None) -> None:
    """bus's sessions hand zenoh's rx, acceptor, application and network runtimes to its tx
    thread (bus.ZENOH_RUNTIME): samples still flow, and no other zenoh thread exists. The
    control, zenoh's own layout ("()"), has them; an explicit ZENOH_RUNTIME wins."""
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    if runtime is not None:
        env["ZENOH_RUNTIME"] = runtime
    out = subprocess.run([sys.executable, "-m", "tests.plant.runtime_probe", endpoint],
                         capture_output=True, text=True, timeout=50, cwd=ROOT, env=env)
    assert out.returncode == 0, out.stderr
    seen = json.loads(out.stdout.splitlines()[-1])
    assert seen["samples"] >= 20, seen
    others = [n for n in seen["threads"] if n.split("-")[0] in ("rx", "acc", "app", "net")]
    if runtime is None:
        assert any(n.startswith("tx-") for n in seen["threads"]) and not others, seen
    else:
        assert others, seen
