"""The whole cell end to end: `eplcell up` with all six appliances in namespaces, 20 s per source.

What the bounds mean. On path 1 (the loop) the ball runs round the table along its walls, its
RMS distance from the robot's parked pose ~200 mm. A robot that does not follow scores that; one
that lags by seconds or chases hot pixels scores close to it. The cell's RMS must be within three
quarters of it, and its median error within 40 mm, two ball diameters: the median says the robot
follows, the RMS bound that it did not stop following for long. Measured (docs/BENCHMARKS.md, low
speed, 2 ms cycle): event path RMS 13-15 mm and median 12-14 mm in most runs; on this 2-core
host a run where the MN drops the camera CN during a host stall reaches RMS 50-110 mm (the robot
holds its last target until the camera is back; one event run on 2026-12-16: RMS 106 mm with a
median of 2.8 mm, CNs dropped four times in 10 s of host stalls), inside both bounds; frame path
RMS 13-48 mm, its tail from the vision PC's stale spells when the nodes take the cores.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eplcell.cell import can_use_netns

pytestmark = [pytest.mark.skipif(can_use_netns() is not None,
                                 reason=f"needs root and ip netns: {can_use_netns()}"),
              pytest.mark.netns]

MEDIAN_BOUND_MM = 40.0
#: RMS at most this share of a parked robot's: the tails are host stalls (a CN dropped, the
#: robot holding its last target) and, on the frame path, the vision PC's stale spells (a normal
#: process under the SCHED_FIFO nodes and plant); the median must still be within 40 mm
RMS_SHARE = {"event": 0.75, "frame": 0.75}
SETTLE_S = 5.0
HOME_MM = (200.0, 150.0)  # the robot's parked pose: the table centre (the panel's HOME)  # the report leaves out the first 5 s (boot, operator reset, path prelude)


def parked_rms_mm(run: Path) -> float:
    """The error of a robot that stays where it started, from the same run's truth (the
    ball's distance from the parked pose)."""
    tr = np.load(run / "score.npz")["truth"]
    t = (tr["t_ns"] - tr["t_ns"][0]) / 1e9
    tr = tr[t >= SETTLE_S]
    d = np.hypot(tr["ball_x_mm"] - HOME_MM[0], tr["ball_y_mm"] - HOME_MM[1])
    return float(np.sqrt(np.mean(d ** 2)))


@pytest.mark.timeout(200)
@pytest.mark.parametrize("source", ["event", "frame"])
def test_the_robot_follows_the_ball_and_the_report_is_complete(tmp_path: Path,
                                                               source: str) -> None:
    run = tmp_path / "run"
    if source == "event":
        # into a folder an earlier run used: its files must not be read as this run's (the
        # operator took its closed safety relay for this one's, and the ball never moved)
        run.mkdir()
        (run / "topology.json").write_text(json.dumps({"transport": "raw"}))
        (run / "cn_io.app.json").write_text(json.dumps({"relay": {"state": "RUN"}}))
        report_path = tmp_path / "report.json"
    else:  # inside the run folder, which `up` has yet to make (as `eplcell compare` asks)
        report_path = run / "report.json"
    r = subprocess.run([sys.executable, "-m", "eplcell", "up", "--duration", "20",
                        "--source", source, "--speed", "low", "--path", "1", "--seed", "1",
                        "--run-dir", str(run), "--report", str(report_path)],
                       capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    # the live status (a line each 0.5 s when stderr is no terminal): states and the error
    status = [ln for ln in r.stderr.splitlines() if ln.startswith("plant=")]
    assert len(status) > 20, r.stderr[-2000:]
    assert any("cn_camera=OPERATIONAL" in ln and "vision_pc=running" in ln
               for ln in status[-10:]), status[-10:]
    assert sum("tracking error" in ln for ln in status) > 10, status[-10:]
    rep = json.loads(report_path.read_text())
    # the report: every field the issue names, with figures in it
    assert rep["source"] == source
    assert rep["nodes"] == {"1": "OPERATIONAL", "2": "OPERATIONAL", "3": "OPERATIONAL",
                            "240": "OPERATIONAL"}
    err, lat = rep["tracking_error_mm"], rep["latency_ms"]
    # >= 5 s of 1 kHz truth scored: a fresh clone's first run spends seconds loading numba's
    # caches before the plant's clock starts, so the 15 s after the settle time may shrink
    assert {"rms", "p95", "max"} <= set(err) and err["n"] >= 5_000
    assert {"p50", "p99", "max"} <= set(lat) and lat["n"] > 50
    assert 0 < lat["p50"] <= lat["p99"] <= lat["max"]
    assert set(rep["cpu_percent"]) == {"plant", "mn_panel", "cn_camera", "cn_drive", "cn_io",
                                       "vision_pc"}
    assert all(v > 0 for v in rep["cpu_percent"].values())
    rates = rep["data_rate_bytes_per_s"]
    assert rates["raw_events"] > rates["ldsi_output"] > 0 and rates["frames"] > 0
    assert report_path.with_suffix(".png").stat().st_size > 10_000
    # the robot follows the ball
    parked = parked_rms_mm(run)
    assert parked > 100.0  # the ball did go round the table
    assert err["rms"] < RMS_SHARE[source] * parked and err["p50"] < MEDIAN_BOUND_MM, (err, parked)
    # the run folder tells what ran where
    topo = json.loads((run / "topology.json").read_text())
    assert topo["transport"] == "raw" and set(topo["nodes"]) == set(rep["cpu_percent"])
