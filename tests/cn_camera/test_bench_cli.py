"""`eplcell bench tracker` and `eplcell bench ldsi --recording` on small real files (smoke: the
variants and presets are there, the figures are numbers, bad input is one line)."""
from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner

from appliances.common.recordings import write_events
from appliances.cn_camera.synthetic import BallScene, generate
from eplcell.cli import cli


def _record(path, duration: str):
    r = CliRunner().invoke(cli, ["record", "--offline", "--duration", duration, "--path", "loop",
                                 "--speed", "high", "-o", str(path)], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    return path


def test_bench_tracker_on_an_offline_recording(tmp_path):
    rec = _record(tmp_path / "rec.npz", "4")
    r = CliRunner().invoke(cli, ["bench", "tracker", str(rec), "--json"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    rows = json.loads(r.output)["variants"]
    assert list(rows) == ["paper", "+ mask", "+ gate", "+ centroid", "fresh", "fresh + fit"]
    fit, paper = rows["fresh + fit"], rows["paper"]
    assert fit["positions"] > paper["positions"]  # one per batch, not one per 20 events
    assert fit["error_mm_moving"]["p50"] < paper["error_mm_moving"]["p50"]
    assert fit["stamp_age_ms_moving"]["p99"] <= 1.0  # within the batch that gave it
    # the paper's winner lies on the ball's rim, ~6 px from its centre: most of its positions
    # are outliers by the 5-px count, the fit's almost none
    assert fit["positions_far_off"] < 0.1 * paper["positions_far_off"]
    bad = tmp_path / "bad.npz"
    np.savez(bad, nothing=np.zeros(3))
    r = CliRunner().invoke(cli, ["bench", "tracker", str(bad)])
    assert r.exit_code == 2 and "not an eplcell record file" in r.output


def test_bench_ldsi_on_a_recording(tmp_path):
    rec = tmp_path / "rec.aedat"
    write_events(rec, generate(BallScene(duration_s=1.0, noise_hz=1.0, seed=5)).events, 128, 128)
    r = CliRunner().invoke(cli, ["bench", "ldsi", "--recording", str(rec), "--hot-learn-ms", "0",
                                 "--json"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    (row,) = json.loads(r.output)["recordings"]
    assert set(row["baf_kept"]) == {"2 ms", "10 ms"}
    assert list(row["presets"]) == ["plant low", "plant medium", "plant high"]
    low = row["presets"]["plant low"]
    assert 0 < low["kept"] < 1.5 and low["positions"] > 0 and low["agreement_px"]["p50"] < 3


def test_bench_rests_scores_the_position_held_at_each_rest(tmp_path):
    rec = _record(tmp_path / "rec.npz", "20")
    r = CliRunner().invoke(cli, ["bench", "rests", str(rec), "--json"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    # the loop's first corner stop (seed 0, high): the node's chain holds the ball within 3 mm
    assert out["rests"] >= 1 and out["held_mm"]["max"] < 3.0
    short = _record(tmp_path / "short.npz", "4")
    r = CliRunner().invoke(cli, ["bench", "rests", str(short)])
    assert r.exit_code == 1 and "no rest of the ball" in r.output
    bad = tmp_path / "bad.npz"
    np.savez(bad, nothing=np.zeros(3))
    r = CliRunner().invoke(cli, ["bench", "rests", str(bad)])
    assert r.exit_code == 2 and "not an eplcell record file" in r.output
