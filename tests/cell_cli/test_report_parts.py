"""The report's algorithm cost and latency breakdown, from a run folder's figures."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from eplcell import report as rep


def _run_dir(tmp_path: Path) -> Path:
    cam = {"uptime_s": 10.0,
           "algorithm": {"cpu_ns": 400_000_000, "positions_delivered": 8000,
                         "cpu_us_per_position": 50.0,
                         "stage_share": {"hot_pixel_mask": 0.1, "ldsi": 0.6, "tracker": 0.3}},
           "latency_parts_us": {k: {"n": 8000, "p50": 100.0 * (i + 1), "p99": 300.0 * (i + 1),
                                    "max": 900.0}
                                for i, k in enumerate(("plant_batching", "bus", "camera",
                                                       "wait_for_preq"))}}
    vision = {"algorithm": {"cpu_ns": 1_500_000_000, "positions_delivered": 600,
                            "cpu_us_per_position": 2500.0, "uptime_s": 10.0}}
    panel = {"loop": {"latency": {"sensor_to_preq_us": {"n": 8000, "p50": 1200.0,
                                                        "p99": 2900.0, "max": 5000.0},
                                  "arrival_to_preq_us": {"n": 8000, "p50": 150.0, "p99": 400.0,
                                                         "max": 800.0}}}}
    for name, d in (("cn_camera.app.json", cam), ("vision_pc.status.json", vision),
                    ("mn_panel.app.json", panel), ("score.json", {"wall_s": 10.0})):
        (tmp_path / name).write_text(json.dumps(d))
    return tmp_path


def test_algorithm_cost_per_path_apart_from_the_process(tmp_path: Path) -> None:
    report, arrays = rep.build(_run_dir(tmp_path), source="event",
                               cpu_percent={"cn_camera": 30.0, "vision_pc": 20.0})
    a = report["algorithm_cost"]
    assert a["event"]["cpu_us_per_s"] == pytest.approx(40_000.0)  # 0.4 s CPU in 10 s
    assert a["event"]["percent_of_core"] == pytest.approx(4.0)
    assert a["event"]["overhead_percent"] == pytest.approx(26.0)
    assert a["frame"]["cpu_us_per_position"] == pytest.approx(2500.0)
    assert a["frame"]["positions_per_s"] == pytest.approx(60.0)
    parts = report["latency_breakdown_ms"]
    assert list(parts) == list(rep.LATENCY_PARTS)
    assert parts["panel_step"]["p50"] == pytest.approx(0.15)
    assert parts["wait_for_preq"]["p99"] == pytest.approx(1.2)
    text = rep.table(report)
    assert "algorithm, event path" in text and "latency parts" in text
    png = tmp_path / "report.png"
    rep.picture(png, report, arrays)
    assert png.stat().st_size > 10_000


def test_frame_source_has_no_event_breakdown(tmp_path: Path) -> None:
    report, _ = rep.build(_run_dir(tmp_path), source="frame", cpu_percent={})
    assert report["latency_breakdown_ms"] == {}
    assert report["algorithm_cost"]["event"]["process_percent"] is None


def _samples_run_dir(tmp_path: Path) -> tuple[Path, int]:
    """A run folder whose panel and camera saved their samples: 20 s of 1 kHz positions, the
    first 3 s (the boot: the light coming on) with a 42 ms latency, the rest 1-2 ms."""
    import numpy as np

    run = _run_dir(tmp_path)
    t0 = 1_797_000_000_000_000_000
    truth = np.zeros(20_000, dtype=[("t_ns", "<i8"), ("tcp_x_mm", "<f4"), ("tcp_y_mm", "<f4"),
                                    ("ball_x_mm", "<f4"), ("ball_y_mm", "<f4"),
                                    ("ball_vx_mm_s", "<f4"), ("ball_vy_mm_s", "<f4")])
    truth["t_ns"] = t0 + np.arange(20_000) * 1_000_000
    np.savez(run / "score.npz", truth=truth)
    t = t0 + 1_000_000_000 + np.arange(19_000, dtype=np.int64) * 1_000_000  # from 1 s on
    boot = t < t0 + 3_000_000_000
    sensor = np.where(boot, 42_000_000, 1_000_000 + (np.arange(t.size) % 1000) * 1000)
    np.savez(run / "mn_panel.latency.npz", t_ns=t, sensor_ns=sensor,
             arrival_ns=np.full(t.size, 150_000))
    parts = {"plant_batching": np.where(boot, 40_000_000, 200_000), "bus": np.full(t.size, 1),
             "camera": np.full(t.size, 2), "wait_for_preq": np.full(t.size, 3)}
    np.savez(run / "cn_camera.latency.npz", t_ns=t, **parts)
    return run, int(np.count_nonzero(t >= t0 + 5_000_000_000))


def test_latency_over_the_tracking_errors_window_and_the_boot_apart(tmp_path: Path) -> None:
    run, n_window = _samples_run_dir(tmp_path)
    report, arrays = rep.build(run, source="event", cpu_percent={}, settle_s=5.0)
    la = report["latency_ms"]
    assert la["n"] == n_window  # from 5 s after the first truth record on
    assert la["max"] == pytest.approx(1.999)  # the boot's 42 ms left out ...
    assert la["before_window"] == {"n": 4000, "max": pytest.approx(42.0)}  # ... and shown
    assert "before the window: 4000 samples, max 42.00" in rep.table(report)
    parts = report["latency_breakdown_ms"]
    assert parts["plant_batching"]["max"] == pytest.approx(0.2)
    assert parts["panel_step"]["n"] == n_window
    # the picture's histogram is the window's too
    edges, counts = arrays["latency_hist_ms"]
    assert counts.sum() == n_window and counts[edges[:-1] >= 10].sum() == 0
    # without the settle time everything counts
    whole, _ = rep.build(run, source="event", cpu_percent={}, settle_s=0.0)
    assert whole["latency_ms"]["max"] == pytest.approx(42.0)
    assert whole["latency_breakdown_ms"]["plant_batching"]["max"] == pytest.approx(40.0)
