"""The plant process on zenoh: it obeys the I/O node's outputs, takes button presses from
`eplcell button`, and `eplcell record` saves its stream."""
from __future__ import annotations

import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from appliances.cn_io.paths import ValveSequencer
from appliances.common import bus
from appliances.common.fivebar import FiveBarGeometry, inverse, table_to_robot
from appliances.common.events import EventLabel
from tests.helpers import stop_process


@pytest.fixture
def plant_proc(endpoint: str):
    proc = subprocess.Popen([sys.executable, "-m", "appliances.plant", "--listen", endpoint,
                             "--seed", "3", "--duration", "40"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        yield proc, endpoint
    finally:
        stop_process(proc)


def _cli(*args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "eplcell", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.timeout(90)
def test_plant_obeys_outputs_buttons_and_records(plant_proc, tmp_path) -> None:
    proc, ep = plant_proc
    s = bus.open_session(listen=[], connect=[ep])
    try:
        truth = bus.BusSubscriber(s, bus.Key.TRUTH)
        first = truth.recv(timeout=30)
        assert first is not None, proc.stderr.read1().decode() if proc.poll() is not None else "no truth"
        x0 = float(first["truth"]["ball_x_mm"][-1])
        out = bus.BusPublisher(s, bus.Key.OUTPUTS)
        rec = np.zeros(1, bus.OUTPUTS_DTYPE)
        rec["valves"], rec["light"] = 1 << 4, 1  # mid-left jet: ball to +x
        deadline = time.monotonic() + 10
        x = x0
        while time.monotonic() < deadline and x < x0 + 50:
            out.put([rec])
            m = truth.recv(timeout=0.1)
            if m is not None:
                x = float(m["truth"]["ball_x_mm"][-1])
        assert x > x0 + 50
        assert truth.stats.gaps == 0

        r = _cli("button", "estop-robot", "press", "--connect", ep)
        assert r.returncode == 0, r.stderr
        truth.drain()
        m = truth.recv(timeout=2)
        assert m["truth"]["buttons"][-1] & (1 << bus.Button.ESTOP_ROBOT)
        assert _cli("button", "estop-robot", "release", "--connect", ep).returncode == 0

        geom = FiveBarGeometry()  # the drive's angles: the TCP shows up in the truth
        xi, sigma = inverse(geom, *table_to_robot(geom, 120.0, 90.0))
        ang = np.zeros(1, bus.ANGLES_DTYPE)
        ang["motor1_rad"], ang["motor2_rad"] = xi, sigma
        bus.BusPublisher(s, bus.Key.ANGLES).put([ang])
        deadline = time.monotonic() + 5
        tcp = (np.nan, np.nan)
        while time.monotonic() < deadline and not np.isfinite(tcp[0]):
            m = truth.recv(timeout=0.2)
            if m is not None:
                tcp = (float(m["truth"]["tcp_x_mm"][-1]), float(m["truth"]["tcp_y_mm"][-1]))
        np.testing.assert_allclose(tcp, (120.0, 90.0), atol=0.01)

        stop = threading.Event()

        def shuttle() -> None:  # an I/O node running line_x, so the ball moves while recording
            seq = ValveSequencer("line_x", "high")
            t0 = time.monotonic()
            while not stop.is_set():
                rec["valves"] = seq.step(time.monotonic() - t0)
                out.put([rec])
                time.sleep(0.005)
        th = threading.Thread(target=shuttle)
        th.start()
        f = tmp_path / "rec.npz"
        try:
            r = _cli("record", "--duration", "1.5", "-o", str(f), "--connect", ep, "--frames")
        finally:
            stop.set()
            th.join()
        assert r.returncode == 0, r.stderr
        d = np.load(f)
        assert len(d["events"]) == len(d["labels"]) > 100
        assert np.all(np.diff(d["events"]["t"]) >= 0)
        assert (d["labels"] == EventLabel.BALL).any() and (d["labels"] == EventLabel.NOISE).any()
        assert 80 <= len(d["frames"]) <= 110 and d["frames"].shape[1:] == (480, 640)
    finally:
        s.close()


def test_bad_arguments_give_one_line_errors() -> None:
    r = _cli("button", "estop-robot", "push")
    assert r.returncode != 0 and "push" in r.stderr
    r = _cli("button", "reset", "press", "--connect", "localhost")
    assert r.returncode != 0 and "endpoint" in r.stderr
    r = _cli("record", "--duration", "1", "-o", "x.txt", "--offline")
    assert r.returncode != 0 and ".npz" in r.stderr
    r = subprocess.run([sys.executable, "-m", "appliances.plant", "--speed-factor", "0"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "speed-factor" in r.stderr


@pytest.mark.timeout(60)
def test_button_without_a_plant_fails_cleanly(endpoint: str) -> None:
    r = _cli("button", "reset", "press", "--connect", endpoint, "--timeout", "1")
    assert r.returncode == 1 and "no plant confirmed" in r.stderr
