"""`eplcell bench motion`: a capture's camera estimates, decoded as the panel decodes them and
replayed through its set-point generator, scored against the run's truth."""
from __future__ import annotations

import struct
import subprocess
import sys
from pathlib import Path

import numpy as np

from appliances.cn_camera.process_data import BALL_SCALE, LAYOUT
from appliances.common import bus
from appliances.common.geometry import BALL_RADIUS_MM, EVENT_CAMERA
from epltools.bench.motion import camera_estimates, replay
from epltools.pcap import PcapWriter

T0 = 1_800_000_000_000_000_000  # ns, CLOCK_REALTIME


def ball(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Still at (150, 150) until 5 s, 100 mm/s along x for 1 s, then still at (250, 150)."""
    x = 150.0 + 100.0 * np.clip(t - 5.0, 0.0, 1.0)
    vx = np.where((t >= 5.0) & (t < 6.0), 100.0, 0.0)
    return x, np.full_like(x, 150.0), vx


def pres(stamp_ns: int, x_mm: float, y_mm: float) -> bytes:
    """The camera CN's PRes on Ethernet with one estimate (the layout's TPDO order)."""
    u, v = EVENT_CAMERA.project(x_mm, y_mm, BALL_RADIUS_MM)
    values = {"BallStamp_U64": ("Q", stamp_ns), "BallX_I32": ("i", round(float(u) * BALL_SCALE)),
              "BallY_I32": ("i", round(float(v) * BALL_SCALE)), "EventsIn_U32": ("I", 0),
              "EventsOut_U32": ("I", 0), "BallValid_U8": ("B", 1)}
    payload = b"".join(struct.pack("<" + values[var.name][0], values[var.name][1])
                       for var in LAYOUT.tpdo)
    epl = bytes([0x04, 0xFF, 1, 0, 0xFD, 0, 0, 0]) + struct.pack("<H", len(payload)) + payload
    return bytes.fromhex("01111e000002") + bytes.fromhex("020000000001") + b"\x88\xab" + epl


def write_run(tmp_path: Path, outlier: bool) -> tuple[Path, Path]:
    t = np.arange(0, 9000) / 1000.0
    x, y, vx = ball(t)
    truth = np.zeros(len(t), bus.TRUTH_DTYPE)
    truth["t_ns"] = T0 + (t * 1e9).astype(np.int64)
    truth["ball_x_mm"], truth["ball_y_mm"], truth["ball_vx_mm_s"] = x, y, vx
    np.savez(tmp_path / "score.npz", truth=truth)
    recs = []
    for k in range(4000, 6000):  # an estimate a cycle while the ball is seen, 0.4 ms on the wire
        stamp = T0 + k * 1_000_000
        recs.append((stamp + 400_000, pres(stamp, float(x[k]), float(y[k]))))
    if outlier:  # the tracker on something else, once, then silence
        recs.append((T0 + 6_034_400_000, pres(T0 + 6_034_000_000, 290.0, 170.0)))
    with open(tmp_path / "seg.pcap", "wb") as f:
        w = PcapWriter(f)
        for t_ns, frame in recs:
            w.write(t_ns, frame)
    return tmp_path, tmp_path / "seg.pcap"


def test_the_estimates_are_read_as_the_panel_reads_them(tmp_path: Path) -> None:
    _, pcap = write_run(tmp_path, outlier=False)
    est = camera_estimates(pcap)
    assert len(est) == 2000
    x, y, _ = ball((est["stamp"] - T0) / 1e9)
    assert np.max(np.hypot(est["x_mm"] - x, est["y_mm"] - y)) < 0.2  # 1/16 px, the calibration


def test_the_replay_scores_the_set_positions_against_the_truth(tmp_path: Path) -> None:
    run, pcap = write_run(tmp_path, outlier=True)
    truth = np.load(run / "score.npz")["truth"]
    r = replay(camera_estimates(pcap), truth)
    assert r["estimates"] == 2001 and r["still"]["n"] > 2500 and r["moving"]["n"] > 900
    # exact estimates (to 1/16 px): the arm ends on the ball, the lone outlier 45 mm away is
    # not followed
    assert r["still"]["p50"] < 0.5, r
    assert r["moving"]["p50"] < 1.0, r


def test_a_run_without_its_truth_is_a_one_line_error(tmp_path: Path) -> None:
    _, pcap = write_run(tmp_path, outlier=False)
    (tmp_path / "score.npz").unlink()
    out = subprocess.run([sys.executable, "-m", "eplcell", "bench", "motion", str(tmp_path),
                          "--capture", str(pcap)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 1 and "no score.npz" in out.stderr.strip().splitlines()[-1]
    assert "Traceback" not in out.stderr
