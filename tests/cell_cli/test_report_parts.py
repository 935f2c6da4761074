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
