"""`eplcell compare`: which `eplcell up` runs it sequences, how it names their rows, and the one-line
errors of its lists. The runs themselves are `eplcell up` (tests/cell_cli/test_whole_cell.py)."""
from __future__ import annotations

import subprocess
import sys

from eplcell.commands.compare import Run, plan, table


def test_the_default_plan_is_event_then_frame_at_each_speed() -> None:
    runs = plan(("low", "high"), ("fresh",), ("cyclic",))
    assert runs == [Run("low", "event", "event", "fresh", "cyclic"),
                    Run("low", "frame", "frame", None, "cyclic"),
                    Run("high", "event", "event", "fresh", "cyclic"),
                    Run("high", "frame", "frame", None, "cyclic")]


def test_trackers_and_motions_each_give_their_own_rows() -> None:
    runs = plan(("medium",), ("fresh", "paper"), ("cyclic", "profile"))
    assert [(r.label, r.tracker, r.motion) for r in runs] == [
        ("event", "fresh", "cyclic"), ("event-paper", "paper", "cyclic"),
        ("frame", None, "cyclic"),
        ("event-profile", "fresh", "profile"), ("event-paper-profile", "paper", "profile"),
        ("frame-profile", None, "profile")]
    assert len({r.label for r in runs}) == len(runs)  # each run its own folder and row


def _row(rms: float, p50: float) -> dict:
    return {"rms_mm": rms, "p95_mm": None, "moving_p50_mm": 2.0, "moving_p95_mm": 5.0,
            "still_p50_mm": 2.5, "lat_p50_ms": p50, "lat_p99_ms": 4 * p50, "lat_max_ms": None,
            "sensor_bytes_per_s": 1000.0, "path_bytes_per_s": 500.0, "cpu_total": 120.0,
            "latency_breakdown_ms": {}}


def test_the_table_pairs_event_and_frame_rows_of_one_motion_mode() -> None:
    text = table({"low": {"event": _row(4.0, 1.0), "frame": _row(8.0, 20.0),
                          "event-paper-profile": _row(9.0, 2.0),
                          "event-profile": _row(6.0, 1.5), "frame-profile": _row(18.0, 30.0)}})
    lines = text.splitlines()
    assert len({len(ln) for ln in lines[:2]}) == 1  # the header as wide as its rule
    assert any(ln.split()[:2] == ["low", "event-paper-profile"] for ln in lines)
    ratios = [ln.strip() for ln in lines if "frame/event" in ln]
    assert ratios == ["frame/event: latency p50 x20.0, p99 x20.0; RMS error x2.0",
                      "(profile) frame/event: latency p50 x20.0, p99 x20.0; RMS error x3.0"]


def test_an_unknown_motion_is_a_one_line_error() -> None:
    r = subprocess.run([sys.executable, "-m", "eplcell", "compare", "--motions", "cyclic,csp"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].endswith(
        "Invalid value for --motions: unknown csp; a comma list of cyclic, profile"), r.stderr
    assert "Traceback" not in r.stderr
