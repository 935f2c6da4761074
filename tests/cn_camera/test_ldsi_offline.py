"""Readers/writers and `eplcell ldsi` end to end (real files in tmp_path, the real CLI)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from appliances.cn_camera.ldsi import Ldsi
from appliances.cn_camera.presets import PRESETS
from appliances.common.recordings import RecordingError, open_events, read_events, write_events
from appliances.cn_camera.synthetic import BallScene, generate
from appliances.common.events import EVENT_DTYPE
from eplcell.cli import cli

REAL = Path(__file__).resolve().parents[3] / "shared" / "recordings" / \
    "dvxplorer_person_sample.aedat4"
if not REAL.exists():  # worktrees live beside /work/shared; the main repo too
    REAL = Path("/work/shared/recordings/dvxplorer_person_sample.aedat4")


@pytest.fixture(scope="module")
def scene_events() -> np.ndarray:
    return generate(BallScene(duration_s=0.5, noise_hz=1.0, seed=2)).events


def run(*args: str):
    return CliRunner().invoke(cli, ["ldsi", *args], catch_exceptions=False)


@pytest.mark.parametrize("ext", ["npy", "npz", "csv", "aedat4"])
def test_round_trip_every_format(tmp_path, scene_events, ext):
    path = tmp_path / f"ev.{ext}"
    write_events(path, scene_events, 128, 128)
    back, reader = read_events(path)
    assert np.array_equal(back, scene_events)
    assert reader.dropped == 0
    if ext in ("npz", "aedat4"):
        assert (reader.width, reader.height) == (128, 128)
    else:
        assert reader.width is None


def test_csv_header_order_polarity_and_malformed_rows(tmp_path):
    path = tmp_path / "ev.csv"
    path.write_text("x,y,polarity,timestamp\n"
                    "5,6,1,100\n"
                    "7,8,0,200\n"
                    "garbage row\n"
                    "1,2,3\n"
                    "# a comment\n"
                    "9,10,1,nan\n"
                    "11,12,0,400\n")
    ev, reader = read_events(path)
    assert ev.tolist() == [(100, 5, 6, 1), (200, 7, 8, -1), (400, 11, 12, -1)]
    assert reader.dropped == 3


def test_npy_variants(tmp_path):
    plain = np.array([[10, 3, 4, 1], [20, 5, 6, 0]], dtype=np.int64)
    np.save(tmp_path / "a.npy", plain)
    assert read_events(tmp_path / "a.npy")[0].tolist() == [(10, 3, 4, 1), (20, 5, 6, -1)]
    floats = np.array([[10, 3, 4, 1], [np.nan, 5, 6, 0]], dtype=np.float64)
    np.save(tmp_path / "b.npy", floats)
    ev, reader = read_events(tmp_path / "b.npy")
    assert len(ev) == 1 and reader.dropped == 1
    np.save(tmp_path / "c.npy", np.zeros(3, dtype=[("t", "<i8"), ("x", "<i2")]))
    with pytest.raises(RecordingError, match="no field 'y'"):
        read_events(tmp_path / "c.npy")


@pytest.mark.parametrize("name, content", [
    ("junk.aedat4", b"not an aedat file at all"),
    ("junk.npy", b"\x93NUMPY garbage"),
    ("junk.npz", b"PK not a zip"),
    ("junk.csv", b"a,b\n1,2\n"),
])
def test_unreadable_files_raise_recording_error(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(RecordingError):
        read_events(path)


def test_cli_filters_a_csv_like_the_library(tmp_path, scene_events):
    src = tmp_path / "in.csv"
    write_events(src, scene_events, 128, 128)
    result = run(str(src), "-o", str(tmp_path / "out.npy"), "--preset", "high",
                 "--set", "tne=9", "--set", "MTR=4ms", "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    params = PRESETS["high"].replace(TNE=9, MTR=4000)
    expected = Ldsi(params).process(scene_events)
    out = np.load(tmp_path / "out.npy")
    assert np.array_equal(out, expected)
    assert report["events_in"] == len(scene_events)
    assert report["events_out"] == len(expected)
    assert report["reduction"] == pytest.approx(1 - len(expected) / len(scene_events))
    assert report["params"]["MTR"] == 4000 and report["sensor_from"] == "default"
    assert report["events_per_s"] > 0


def test_cli_text_report(tmp_path, scene_events):
    src = tmp_path / "in.npz"
    write_events(src, scene_events, 128, 128)
    result = run(str(src), "-o", str(tmp_path / "out.csv"))
    assert result.exit_code == 0, result.output
    assert "events in  " in result.output and "reduction" in result.output
    assert "M events/s" in result.output
    assert "sensor size from file" in result.output


@pytest.mark.parametrize("args, message", [
    (["--set", "FOO=1"], "NAME one of"),
    (["--set", "ERCO=11"], "outside [0, 10]"),
    (["--set", "ERCO=2ms"], "needs an integer"),
    (["--set", "ERCO"], "NAME=VALUE"),
    (["--preset", "extreme"], "extreme"),
    (["--width", "2"], "2"),
])
def test_cli_bad_arguments(tmp_path, scene_events, args, message):
    src = tmp_path / "in.npy"
    np.save(src, scene_events)
    result = run(str(src), "-o", str(tmp_path / "o.npy"), *args)
    assert result.exit_code == 2
    assert message in result.output


def test_cli_unknown_output_type(tmp_path, scene_events):
    src = tmp_path / "in.npy"
    np.save(src, scene_events)
    result = run(str(src), "-o", str(tmp_path / "o.mp4"))
    assert result.exit_code == 2 and "unknown event file type" in result.output
    assert not (tmp_path / "o.mp4").exists()


def test_cli_unreadable_input_and_events_outside(tmp_path):
    bad = tmp_path / "bad.aedat4"
    bad.write_bytes(b"\x00" * 100)
    result = run(str(bad), "-o", str(tmp_path / "o.npy"))
    assert result.exit_code == 1
    assert "not a readable AEDAT4 file" in result.output
    assert "Stacktrace" not in result.output and len(result.output.splitlines()) == 1

    wide = np.zeros(3, dtype=EVENT_DTYPE)
    wide["x"] = [5, 200, 6]
    np.save(tmp_path / "wide.npy", wide)
    result = run(str(tmp_path / "wide.npy"), "-o", str(tmp_path / "o.npy"))
    assert result.exit_code == 1
    assert "outside the 128×128 sensor" in result.output and "x=200" in result.output
    ok = run(str(tmp_path / "wide.npy"), "-o", str(tmp_path / "o.npy"), "--width", "320")
    assert ok.exit_code == 0, ok.output


def test_cli_sensor_size_conflicts_with_file(tmp_path, scene_events):
    src = tmp_path / "in.npz"
    write_events(src, scene_events, 128, 128)
    result = run(str(src), "-o", str(tmp_path / "o.npy"), "--width", "64")
    assert result.exit_code == 1 and "the file says 128×128" in result.output


def test_large_input_streams_in_chunks_with_progress(tmp_path, scene_events, monkeypatch):
    import eplcell.progress as progress

    monkeypatch.setattr(progress, "PROGRESS_BYTES", 0)  # show the bar for this small file
    many = np.concatenate([scene_events] * 3)
    many["t"] = np.arange(len(many)) * 5
    np.save(tmp_path / "in.npy", many)
    reader = open_events(tmp_path / "in.npy", chunk=1000)
    assert sum(1 for _ in reader.chunks()) == -(-len(many) // 1000)
    result = CliRunner().invoke(cli, ["ldsi", str(tmp_path / "in.npy"), "-o",
                                      str(tmp_path / "o.npy")])
    assert result.exit_code == 0, result.output
    assert "filtering" in result.output  # CliRunner mixes stderr into output


def test_real_dvxplorer_recording(tmp_path):
    if not REAL.exists():
        pytest.skip(f"real recording not found at {REAL} (shared/recordings absent)")
    out = tmp_path / "person.aedat4"
    result = run(str(REAL), "-o", str(out), "--preset", "medium", "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert (report["width"], report["height"], report["sensor_from"]) == (320, 240, "file")
    assert report["events_in"] == 111_954
    assert 0 < report["events_out"] < report["events_in"]
    back, reader = read_events(out)
    assert (reader.width, reader.height) == (320, 240)
    assert len(back) == report["events_out"]
    assert back["x"].max() < 319 and back["y"].max() < 239 and back["x"].min() >= 1
    reductions = []
    for name in ("low", "medium", "high"):
        r = json.loads(run(str(REAL), "-o", str(tmp_path / "o.npy"), "--preset", name,
                           "--json").output)
        reductions.append(r["reduction"])
    assert reductions == sorted(reductions) and reductions[0] < reductions[2]
