"""Every picture the project draws shows something in every panel: the self-score (report.png,
without a capture, as `eplcell up` draws it), `eplcell compare`'s compare.png and `eplcell
latency --plot`. Each PNG is read back and each panel's drawn data counted (the HMI's page is
checked the same way in tests/hmi/test_browser.py)."""
from __future__ import annotations

import json
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from appliances.common.bus import TRUTH_DTYPE
from appliances.mn_panel.latency import LatencyRecorder
from eplcell import report as rep
from eplcell.commands.compare import picture as compare_picture
from eplcell.outputs import final_states
from epltools.analysis.synth import cell_timing, write_capture
from tests.helpers import ink_by_panel

#: coloured pixels a panel with data has at the least (a legend alone has a few hundred)
MIN_INK = 1500


def assert_every_panel_drawn(png: Path, panels: int) -> None:
    ink = ink_by_panel(png, panels)
    assert all(v >= MIN_INK for v in ink), f"{png.name}: an empty panel: {ink}"


def run_folder(tmp: Path, seconds: float = 20.0) -> Path:
    """What a run of the cell leaves for the report, without a capture: the scorer's truth (the
    ball on a circle, the TCP behind it) and the panel's app status with its latency ring."""
    n = int(seconds * 1000)
    t = np.arange(n) / 1000
    truth = np.zeros(n, TRUTH_DTYPE)
    truth["t_ns"] = 1_700_000_000_000_000_000 + (t * 1e9).astype(np.int64)
    truth["ball_x_mm"], truth["ball_y_mm"] = 200 + 120 * np.cos(t), 150 + 90 * np.sin(t)
    truth["tcp_x_mm"], truth["tcp_y_mm"] = 200 + 115 * np.cos(t - 0.05), 150 + 85 * np.sin(t - 0.05)
    np.savez(tmp / "score.npz", truth=truth)
    (tmp / "score.json").write_text(json.dumps({"wall_s": seconds, "rates_bytes_per_s": {}}))
    lat = LatencyRecorder()
    rnd = random.Random(1)
    for _ in range(7879):  # the 30 s run
        lat.pending(0, 0)
        lat.sent(int(rnd.lognormvariate(14.8, 0.6)))
    stats = lat.stats(final=True)  # what the panel writes last
    (tmp / "mn_panel.app.json").write_text(json.dumps({"loop": {"latency": stats}}))
    return tmp


def test_the_checker_finds_an_empty_panel(tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].plot(np.arange(500), np.sin(np.arange(500) / 20) * 10, lw=2)
    ax[1].plot([], [], label="latency")  # axes 0-1, a legend, no bars: the picture
    ax[1].legend()
    fig.savefig(tmp_path / "empty.png", dpi=90)
    plt.close(fig)
    with pytest.raises(AssertionError, match="an empty panel"):
        assert_every_panel_drawn(tmp_path / "empty.png", 2)


def test_report_picture_without_a_capture(tmp_path: Path) -> None:
    run = run_folder(tmp_path)
    report, arrays = rep.build(run, source="event", cpu_percent={"plant": 20.0})
    assert report["latency_ms"]["n"] == 7879 and report["tracking_error_mm"]["n"] > 10_000
    rep.picture(tmp_path / "report.png", report, arrays)
    assert_every_panel_drawn(tmp_path / "report.png", 3)


def test_compare_picture(tmp_path: Path) -> None:
    row = {"rms_mm": 12.0, "lat_p50_ms": 3.0, "lat_p99_ms": 20.0}
    results = {s: {"event": row, "frame": {**row, "rms_mm": 25.0, "lat_p50_ms": 21.0}}
               for s in ("low", "medium", "high")}
    compare_picture(tmp_path / "compare.png", results)
    assert_every_panel_drawn(tmp_path / "compare.png", 2)


def test_latency_plot(tmp_path: Path) -> None:
    write_capture(tmp_path / "seg.pcap", cell_timing(2000))
    r = subprocess.run([sys.executable, "-m", "eplcell", "latency", str(tmp_path / "seg.pcap"),
                        "--plot", str(tmp_path / "lat.png")], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert_every_panel_drawn(tmp_path / "lat.png", 3)


def test_hosts_without_an_nmt_state_end_with_their_process_state() -> None:
    class P:
        def __init__(self, code):
            self.popen = type("Popen", (), {"poll": lambda self: code})()

    class FakeCell:
        procs = {"plant": P(0), "vision_pc": P(3), "mn_panel": P(0)}

        def statuses(self):
            return {"plant": None, "vision_pc": {"frames": 1}, "mn_panel": {"state": "OPERATIONAL"}}

    assert final_states(FakeCell()) == {"plant": "stopped", "vision_pc": "exited with code 3",
                                        "mn_panel": "OPERATIONAL"}
