"""`--events-from`: the plant publishes a recording's events in real time on its event key."""
from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from appliances.common.recordings import write_events
from appliances.common import bus
from appliances.common.events import EVENT_DTYPE
from appliances.plant.replay import EventReplay, SensorMap


def _events(n: int, width: int, height: int, span_us: int, t0: int = 10**15) -> np.ndarray:
    rng = np.random.default_rng(7)
    ev = np.zeros(n, EVENT_DTYPE)
    ev["t"] = t0 + np.sort(rng.integers(0, span_us, n))
    ev["x"] = rng.integers(0, width, n)
    ev["y"] = rng.integers(0, height, n)
    ev["p"] = rng.choice([-1, 1], n)
    return ev


def test_a_larger_sensor_is_binned_and_centred():
    assert SensorMap.fit(128, 128) == SensorMap(1, 0, 0)
    assert SensorMap.fit(320, 240) == SensorMap(3, 10, 24)  # 107 × 80 in the middle
    assert SensorMap.fit(64, 32) == SensorMap(1, 32, 48)
    rep = EventReplay(_events(2000, 320, 240, 50_000), 320, 240)
    ev = rep.between(0, 60_000, 0)
    assert ev["x"].min() >= 10 and ev["x"].max() <= 10 + 106
    assert ev["y"].min() >= 24 and ev["y"].max() <= 24 + 79


def test_ticks_take_their_events_on_the_plant_clock_and_loop():
    src = _events(5000, 128, 128, 100_000)
    rep = EventReplay(src, 128, 128, loop_gap_us=1000)
    base = 5_000_000
    ticks = [rep.between(k * 1000, (k + 1) * 1000, base) for k in range(250)]
    for k, t in enumerate(ticks):  # every event inside its tick
        assert np.all((t["t"] >= base + k * 1000) & (t["t"] < base + (k + 1) * 1000))
    rel = np.concatenate(ticks)["t"] - base
    first, again = rel[rel < rep.period_us], rel[(rel >= rep.period_us) & (rel < 2 * rep.period_us)]
    np.testing.assert_array_equal(first, src["t"] - src["t"][0])  # the recording once ...
    np.testing.assert_array_equal(again - rep.period_us, src["t"] - src["t"][0])  # ... twice
    assert rep.loops >= 1 and rep.published == sum(map(len, ticks))


@pytest.mark.timeout(90)
def test_plant_publishes_the_recording(endpoint: str, tmp_path) -> None:
    rec = tmp_path / "rec.aedat"
    src = _events(20_000, 128, 128, 1_000_000)
    src["x"] = 40 + src["x"] % 8  # a recognisable patch
    write_events(rec, src, 128, 128)
    proc = subprocess.Popen([sys.executable, "-m", "appliances.plant", "--listen", endpoint,
                             "--duration", "30", "--no-frames", "--events-from", str(rec)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        s = bus.open_session(listen=[], connect=[endpoint])
        try:
            sub = bus.BusSubscriber(s, bus.Key.EVENTS)
            got, deadline = [], time.monotonic() + 40
            while time.monotonic() < deadline and sum(map(len, got)) < 5000:
                m = sub.recv(timeout=0.5)
                if m is not None and len(m["events"]):
                    got.append(np.array(m["events"]))
                    assert m["events"]["t"][-1] * 1000 <= m.t_data_ns  # none after its tick
        finally:
            s.close()
        ev = np.concatenate(got) if got else np.zeros(0, EVENT_DTYPE)
        assert len(ev) >= 5000, proc.stderr.read1().decode() if proc.poll() is not None else ""
        assert ev["x"].min() >= 40 and ev["x"].max() < 48  # the recording's, not the ball's
        assert abs(ev["t"][-1] / 1e6 - time.time()) < 5  # on the plant's (wall) clock
    finally:
        proc.terminate()
        proc.wait(10)


def test_unreadable_recording_is_a_one_line_error(tmp_path):
    bad = tmp_path / "bad.aedat"
    bad.write_bytes(b"nothing here")
    r = subprocess.run([sys.executable, "-m", "appliances.plant", "--events-from", str(bad),
                        "--duration", "1"], capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "--events-from" in r.stderr and "not an AEDAT" in r.stderr
    assert "Traceback" not in r.stderr
