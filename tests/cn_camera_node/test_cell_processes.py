"""The camera CN as a process in a small real cell: plant + camera CN + MN over UDP.

Processes: ``python -m appliances.plant`` (zenoh on a free port), ``python -m
appliances.cn_camera`` (CN 1) and an MN with the camera's mirror (mn_observer.py, which logs
what CN 1's PRes carries), all on POWERLINK/UDP at 127.0.11.0. The test itself stands in for
cn_io: it publishes the valve outputs of the low-speed ``loop`` path on ``cell/io/outputs``
(ValveSequencer, bus API), and records the plant's ground truth (``cell/plant/truth``).

Checked: the PRes position is within a few pixels of the true ball centre projected with the
event camera's calibration (the tracker reports an edge pixel, so the ball radius is the
floor); SDO writes of the presets through the MN's control socket (`eplcell sdo write`) change
the events-out rate (low vs high), and ERCO = 0 freezes EventsOut_U32 in every PRes after the
SDO answer (the write acts on the next batch); out-of-range writes come back as aborts and the
CN keeps cycling.
Set CAMAPP_REPORT=path to get the measured figures as JSON.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from appliances.cn_camera import params as P
from appliances.cn_camera import process_data as pd
from appliances.cn_camera.presets import PRESETS
from appliances.cn_io.paths import ValveSequencer
from appliances.common import bus
from appliances.common.bus import OUTPUTS_DTYPE, Key
from appliances.common.geometry import BALL_RADIUS_MM, EVENT_CAMERA
from epl.clock import now_ns
from epl.constants import SdoAbortCode as A
from epl.runtime.control import request
from eplcell.cell import Cell
from eplcell.topology import CellOptions
from tests.helpers import ROOT, child_env, eventually, free_port, read_json, wait_for

UDP_BASE = "127.0.11.0"
CYCLE_US = 2000  # the 2-core CI host is shared: 2 ms keeps the MN's grid on this load
PRES_TIMEOUT_US = 1500
#: the ball's radius on the sensor, px (≈ 6.3): the tracker's winner is an edge pixel
BALL_PX = EVENT_CAMERA.fx * BALL_RADIUS_MM / (EVENT_CAMERA.C[2] - BALL_RADIUS_MM)


def pres_rows(path: Path) -> np.ndarray:
    """The observer's log: t_ns stamp x16 y16 in out valid, one row per change."""
    try:
        text = path.read_text()
    except OSError:
        return np.zeros((0, 7), np.int64)
    lines = text.splitlines()
    if lines and not text.endswith("\n"):
        lines = lines[:-1]  # a line being written
    return np.array([[int(v) for v in ln.split()] for ln in lines], dtype=np.int64).reshape(-1, 7)


class Valves(threading.Thread):
    """cn_io's part: the valve outputs of one path on cell/io/outputs, every 10 ms."""

    def __init__(self, session, path: str, speed: str) -> None:
        super().__init__(daemon=True, name="valves")
        self.pub = bus.BusPublisher(session, Key.OUTPUTS)
        self.seq = ValveSequencer(path, speed)
        self.halt = threading.Event()

    def run(self) -> None:
        t0 = time.monotonic()
        rec = np.zeros(1, OUTPUTS_DTYPE)
        while not self.halt.wait(0.01):
            rec["t_ns"], rec["valves"], rec["light"] = now_ns(), self.seq.step(
                time.monotonic() - t0), 1
            self.pub.put([rec], t_data_ns=int(rec["t_ns"][0]))

    def stop(self) -> None:
        self.halt.set()
        self.join(5)
        self.pub.close()


def sdo_cli(run: Path, *args: str) -> subprocess.CompletedProcess:
    """`eplcell sdo ...` against the running MN (the camera's types given: see the report)."""
    return subprocess.run([sys.executable, "-m", "eplcell", "sdo", *args, "--run-dir", str(run)],
                          cwd=ROOT, env=child_env(), capture_output=True, text=True, timeout=30)


def observer(run: Path) -> list[str]:
    """The MN in the panel's place: mn_observer.py, logging CN 1's PRes to pres.txt."""
    return [sys.executable, "-m", "tests.cn_camera_node.mn_observer", "--transport", "udp",
            "--udp-base", UDP_BASE, "--cycle-us", str(CYCLE_US), "--pres-timeout-us",
            str(PRES_TIMEOUT_US), "--control", str(run / "mn_panel.sock"), "--out",
            str(run / "pres.txt"), "--status-file", str(run / "mn_panel.status.json")]


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    run = tmp_path_factory.mktemp("camcell")
    opts = CellOptions(seed=3, udp_base=UDP_BASE, zenoh_port=free_port(), operator_ack=False,
                       score=False)
    session = valves = truth = None
    with Cell(str(run), "udp", CYCLE_US, appliances=("plant", "cn_camera", "mn_panel"),
              options=opts, stand_ins={"mn_panel": observer(run)},
              extra_args={"plant": ["--no-frames"], "cn_camera": ["--members", "240,1"]}) as c:
        try:
            # the cell is up when the MN has CN 1 OPERATIONAL and the camera filters events
            def up() -> bool:
                dead = c.failed()
                assert not dead, f"{dead[0].name} exited: {dead[0].log_tail(40)}"
                mn = read_json(run / "mn_panel.status.json")
                return (mn.get("cns", {}).get("1", {}).get("state") == "OPERATIONAL"
                        and read_json(run / "cn_camera.app.json").get("batches", 0) > 100
                        and (run / "mn_panel.sock").exists())

            wait_for(up, 90, "CN 1 OPERATIONAL at the MN and the camera filtering", step=0.2)
            # our session joins the running plant (zenoh's connect retries back off: opening it
            # before the plant listens could connect it seconds late)
            zenoh_ep = c.settings["plant"].zenoh_listen[0]
            session = bus.client_session(connect=[zenoh_ep], listen=[])
            truth = bus.BusSubscriber(session, Key.TRUTH, maxsize=100_000)
            valves = Valves(session, "loop", "low")
            assert eventually(lambda: truth.stats.received >= 10, 30, 0.05), \
                "no ground truth from the plant"
            valves.start()  # the ball starts along the loop now
            yield run, truth, {n: p.popen for n, p in c.procs.items()}
        finally:
            if valves is not None and valves.is_alive():
                valves.stop()
            if truth is not None:
                truth.close()
            if session is not None:
                session.close()


def truth_px(truth_msgs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground truth as (t_ns, u, v, speed_mm_s), projected with the event camera calibration."""
    rec = np.concatenate([m["truth"] for m in truth_msgs])
    rec = rec[np.argsort(rec["t_ns"])]
    u, v = EVENT_CAMERA.table_to_pixel(rec["ball_x_mm"], rec["ball_y_mm"], BALL_RADIUS_MM)
    # the plant publishes its own projection too: the calibration the CN is scored with is it
    assert np.allclose(u, rec["ball_u_px"], atol=0.05) and np.allclose(v, rec["ball_v_px"],
                                                                       atol=0.05)
    return rec["t_ns"], np.stack([u, v], 1), np.hypot(rec["ball_vx_mm_s"], rec["ball_vy_mm_s"])


def ratio(rows: np.ndarray, t0: int, t1: int) -> tuple[float, int]:
    """events-out / events-in over [t0, t1) of the PRes log (counter differences)."""
    sel = rows[(rows[:, 0] >= t0) & (rows[:, 0] < t1)]
    if len(sel) < 2:
        return float("nan"), 0
    d_in, d_out = sel[-1, 4] - sel[0, 4], sel[-1, 5] - sel[0, 5]
    return (d_out / d_in if d_in else float("nan")), int(d_in)


@pytest.mark.timeout(180)
def test_pres_tracks_the_ball_and_sdo_changes_the_filter(cell) -> None:
    run, truth, procs = cell
    report: dict = {"cycle_us": CYCLE_US}
    time.sleep(6.0)  # prelude (2 s) and the first corners of the low-speed loop

    # -- SDO: preset low, then high, by `eplcell sdo write` through the MN's control socket
    marks = {}
    for name in ("low", "high"):
        number = P.PRESET_NAMES.index(name)
        t_req = now_ns()
        r = sdo_cli(run, "write", "--type", "u8", "1", hex(P.PRESET_INDEX), "0", str(number))
        marks[name] = (t_req, now_ns())
        assert r.returncode == 0, r.stderr
        r = sdo_cli(run, "read", "--type", "u8", "1", hex(P.LDSI_INDEX["TNE"]), "0")
        assert r.returncode == 0 and int(r.stdout) == PRESETS[name].TNE, r.stderr
        time.sleep(2.5)
    # ERCO = 0 closes the filter (no Dlayer input): every PRes the MN gets after the SDO
    # answer must show EventsOut_U32 frozen while EventsIn_U32 goes on
    r = sdo_cli(run, "write", "--type", "u8", "1", hex(P.LDSI_INDEX["ERCO"]), "0", "0")
    t_closed = now_ns()
    assert r.returncode == 0, r.stderr
    time.sleep(0.5)
    # the filter may reopen as soon as the command starts: the closed window ends there, not
    # when the command has returned (a loaded host takes > 100 ms to end a Python process)
    t_reopen_req = now_ns()
    r = sdo_cli(run, "write", "--type", "u8", "1", hex(P.PRESET_INDEX), "0", "1")
    t_reopened = now_ns()
    assert r.returncode == 0, r.stderr
    # out of range: the abort code comes back, the CN stays in the cycle
    sock = str(run / "mn_panel.sock")
    reply = request(sock, {"op": "sdo_write", "node": 1, "index": P.LDSI_INDEX["TNE"], "sub": 0,
                           "data": "0b"})
    assert not reply["ok"] and reply["abort_code"] == A.VALUE_TOO_HIGH
    reply = request(sock, {"op": "sdo_write", "node": 1, "index": P.LDSI_INDEX["MTR"], "sub": 0,
                           "data": "00000000"})
    assert not reply["ok"] and reply["abort_code"] == A.VALUE_TOO_LOW
    gaps = request(sock, {"op": "sdo_read", "node": 1, "index": P.STATUS_INDEX, "sub": 2})
    assert gaps["ok"]
    t_abort = now_ns()
    time.sleep(1.0)
    for name, p in procs.items():
        assert p.poll() is None, f"{name} exited"

    def after_reopen(rows: np.ndarray) -> np.ndarray:
        return rows[rows[:, 0] > t_reopened + 200_000_000] if len(rows) else rows

    def out_after_reopen() -> int:
        after = after_reopen(pres_rows(run / "pres.txt"))
        return int(after[-1, 5] - after[0, 5]) if len(after) > 1 else 0

    # the reopened filter is judged on the ball's events: while the ball rests at a corner of
    # the path, or the plant has fallen behind real time on a loaded host, hardly an event
    # comes out (an after-window of ~1 s showed none in one CI run); a filter still closed
    # never gives one, so wait for the first (20 s at most)
    wait_for(lambda: out_after_reopen() > 0, 20.0,
             "events out of the filter after the reopening write")
    rows = pres_rows(run / "pres.txt")
    assert len(rows) and rows[-1, 0] > t_abort, "no PRes after the aborted writes"
    truth_msgs = truth.drain()
    assert truth_msgs, "no ground truth received"
    t_truth, uv, speed = truth_px(truth_msgs)

    # -- position error: each distinct valid position against the truth at its own stamp
    valid = rows[rows[:, 6] == 1]
    _, first = np.unique(valid[:, 1], return_index=True)
    pos = valid[np.sort(first)]
    pos = pos[(pos[:, 1] >= t_truth[0]) & (pos[:, 1] <= t_truth[-1])]
    assert len(pos) > 100, f"only {len(pos)} valid positions"
    ref = np.stack([np.interp(pos[:, 1], t_truth, uv[:, 0]),
                    np.interp(pos[:, 1], t_truth, uv[:, 1])], 1)
    err = np.hypot(pos[:, 2] / pd.BALL_SCALE - ref[:, 0], pos[:, 3] / pd.BALL_SCALE - ref[:, 1])
    moving = np.interp(pos[:, 1], t_truth, speed) > 50.0
    # the same against the truth when the MN had it (stamp-to-MN latency included)
    late = np.stack([np.interp(pos[:, 0], t_truth, uv[:, 0]),
                     np.interp(pos[:, 0], t_truth, uv[:, 1])], 1)
    err_mn = np.hypot(pos[:, 2] / 16 - late[:, 0], pos[:, 3] / 16 - late[:, 1])
    lat_ms = (pos[:, 0] - pos[:, 1]) / 1e6
    report.update(
        positions=int(len(pos)), moving=int(moving.sum()), ball_radius_px=round(BALL_PX, 2),
        err_px_median=float(np.median(err)), err_px_p90=float(np.percentile(err, 90)),
        err_px_moving_median=float(np.median(err[moving])) if moving.any() else None,
        err_px_at_mn_median=float(np.median(err_mn)),
        stamp_to_mn_ms_p50=float(np.median(lat_ms)), stamp_to_mn_ms_p99=float(
            np.percentile(lat_ms, 99)), bus_gaps=int.from_bytes(bytes.fromhex(gaps["data"]),
                                                                "little"))
    assert moving.sum() > 50, "the ball did not move along the path"
    assert np.median(err[moving]) < BALL_PX + 3.0, report

    # -- the presets change the filtering: out/in over the 2.5 s after each write, and right
    # before / after the "high" write (windows of 200 ms around the SDO ack)
    r_low, n_low = ratio(rows, marks["low"][1], marks["low"][1] + 2_500_000_000)
    r_high, n_high = ratio(rows, marks["high"][1], marks["high"][1] + 2_500_000_000)
    r_before, _ = ratio(rows, marks["high"][0] - 200_000_000, marks["high"][0])
    r_after, _ = ratio(rows, marks["high"][1], marks["high"][1] + 200_000_000)
    report.update(ratio_low=r_low, ratio_high=r_high, events_low=n_low, events_high=n_high,
                  ratio_200ms_before_high=r_before, ratio_200ms_after_high=r_after)
    assert n_low > 1000 and n_high > 1000, report
    assert r_low > 1.5 * r_high, report
    closed = rows[(rows[:, 0] > t_closed) & (rows[:, 0] < t_reopen_req)]
    report.update(closed_pres=int(len(closed)), closed_events_in=int(closed[-1, 4] - closed[0, 4]))
    assert len(closed) > 20 and closed[-1, 4] > closed[0, 4] + 100, report
    assert (closed[:, 5] == closed[0, 5]).all(), (
        "events out after ERCO = 0 was acknowledged", report)
    after = after_reopen(rows)
    report.update(after_reopen_events_in=int(after[-1, 4] - after[0, 4]),
                  after_reopen_events_out=int(after[-1, 5] - after[0, 5]))
    assert after[-1, 5] > after[0, 5], ("the filter did not reopen with the medium preset",
                                        report)

    app = read_json(run / "cn_camera.app.json")
    report.update(batch_cost_us=app.get("batch_cost_us"), tpdo_pack_us=app.get("tpdo_pack_us"),
                  batch_age_us=app.get("batch_age_us"),
                  held_back=app.get("held_back"), overflow=app.get("overflow"),
                  mn=read_json(run / "mn_panel.status.json").get("cns", {}).get("1"))
    if os.environ.get("CAMAPP_REPORT"):
        Path(os.environ["CAMAPP_REPORT"]).write_text(json.dumps(report, indent=1))
    print(json.dumps(report))
