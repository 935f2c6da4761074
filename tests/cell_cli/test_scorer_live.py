"""The scorer's live figure: the tracking error over the last second of the plant's truth."""
from __future__ import annotations

import threading

import numpy as np

from appliances.common import bus
from eplcell.scorer import Scorer


def truth(n: int, t0_ns: int, err_mm: float) -> np.ndarray:
    tr = np.zeros(n, bus.TRUTH_DTYPE)
    tr["t_ns"] = t0_ns + np.arange(n) * 1_000_000
    tr["ball_x_mm"], tr["ball_y_mm"] = 100.0, 100.0
    tr["tcp_x_mm"], tr["tcp_y_mm"] = 100.0 + err_mm, 100.0
    return tr


def test_live_error_covers_the_last_second_only():
    sc = Scorer.__new__(Scorer)  # no zenoh: only the bookkeeping is under test
    sc._lock = threading.Lock()
    sc.truth = []
    assert sc.live() == {}
    sc.truth = [truth(500, 0, 50.0), truth(700, 500_000_000, 50.0), truth(300, 1_200_000_000, 3.0),
                truth(700, 1_500_000_000, 4.0)]
    live = sc.live()
    # the last 1000 records: 300 at 3 mm, 700 at 4 mm
    assert live["error_now_mm"] == 4.0 and live["t_ns"] == 1_500_000_000 + 699_000_000
    assert abs(live["error_rms_mm"] - np.sqrt((300 * 9 + 700 * 16) / 1000)) < 1e-5  # float32
    nan = truth(1000, 3_000_000_000, 0.0)
    nan["tcp_x_mm"] = np.nan  # the robot not yet reported: no figure rather than a wrong one
    sc.truth = [nan]
    assert sc.live() == {}


def test_data_rates_come_from_the_plants_own_counts(tmp_path) -> None:
    """The scorer reports the sensors' rates from the plant's cumulative sensor-output records
    (it no longer receives the frames): the difference of the first and the last heard, over
    the time between them; a malformed record is counted and dropped."""
    import json
    import time

    from tests.helpers import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    plant = bus.open_session(listen=[endpoint])
    try:
        sc = Scorer([endpoint])
        try:
            pub = bus.BusPublisher(plant, bus.Key.SENSOR_OUTPUT)
            deadline = time.monotonic() + 20
            while not pub.matching and time.monotonic() < deadline:
                time.sleep(0.05)
            rec = np.zeros(1, bus.SENSOR_OUTPUT_DTYPE)
            for k, t_s in enumerate((10.0, 10.5, 12.0)):  # 2 s between the first and the last
                rec["t_ns"] = int(t_s * 1e9)
                rec["event_messages"], rec["events"] = 5 + 2000 * k, 100 + 30_000 * k
                rec["event_bytes"] = 7 + 400_000 * k
                rec["frame_messages"], rec["frame_bytes"] = 1 + 128 * k, 3 + 40_000_000 * k
                pub.put([rec])
            plant.put(bus.Key.SENSOR_OUTPUT, b"garbage")
            deadline = time.monotonic() + 10
            while (sc.output_last is None or sc.output_last["t_ns"] != int(12e9)
                   or sc.malformed == 0) and time.monotonic() < deadline:
                time.sleep(0.05)
            sc.write(tmp_path)
        finally:
            sc.close()
    finally:
        plant.close()
    score = json.loads((tmp_path / "score.json").read_text())
    assert score["sensor_output_s"] == 2.0 and score["malformed"] == 1
    assert score["raw_events"] == 60_000
    assert score["messages"]["events"] == [4000, 800_000]
    assert score["messages"]["frames"] == [256, 80_000_000]
    assert score["rates_bytes_per_s"]["events"] == 400_000
    assert score["rates_bytes_per_s"]["frames"] == 40_000_000


def _scorer_like(tmp_path, body: str):
    import subprocess
    import sys

    log = open(tmp_path / "scorer.log", "wb")
    return subprocess.Popen([sys.executable, "-c", body], stdout=log, stderr=log,
                            start_new_session=True), tmp_path / "scorer.log"


def test_a_scorer_that_does_not_stop_leaves_its_stacks_and_is_killed(tmp_path) -> None:
    """The cell's stop: SIGTERM, the time to write; a scorer still there after it (one hung in
    a whole-cell run, and the run's score was lost without a word) is asked for its threads'
    stacks, then killed."""
    import time

    from eplcell.cell import _stop_scorer

    proc, log = _scorer_like(tmp_path, (
        "import faulthandler, signal, sys, threading\n"
        "from eplcell.scorer import STACKS_SIGNAL\n"
        "faulthandler.register(STACKS_SIGNAL, all_threads=True)\n"
        "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
        "def stuck_here():\n"
        "    print('ready', flush=True); sys.stderr.flush(); threading.Event().wait()\n"
        "stuck_here()\n"))
    try:
        deadline = time.monotonic() + 30
        while b"ready" not in log.read_bytes() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _stop_scorer(proc, timeout_s=1.0) is False
        assert proc.poll() is not None
        text = log.read_text()
        assert "stuck_here" in text and "most recent call first" in text, text
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


def test_a_scorer_that_stops_writes_its_score(tmp_path) -> None:
    import json
    import subprocess
    import sys
    import time

    from eplcell.cell import _stop_scorer
    from tests.helpers import free_port

    log = open(tmp_path / "scorer.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "eplcell.scorer", "--connect",
                             f"tcp/127.0.0.1:{free_port()}", "--run-dir", str(tmp_path)],
                            stdout=log, stderr=log, start_new_session=True)
    try:
        time.sleep(2.0)  # its session open (no plant: zenoh keeps retrying the connect)
        assert _stop_scorer(proc, timeout_s=30.0) is True
        assert proc.returncode == 0, (tmp_path / "scorer.log").read_text()
        assert json.loads((tmp_path / "score.json").read_text())["truth_records"] == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
