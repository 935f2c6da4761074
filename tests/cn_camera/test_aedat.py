"""AEDAT 2.0 / 3.1: golden bytes built here from the formats' documented layouts (not by the
writer under test), round trips through the writer, `eplcell ldsi` / `eplcell track` on both,
and bad input: truncated, corrupt, out of order, wrong sensor size."""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from appliances.common import aedat
from appliances.common.recordings import RecordingError, read_events, write_events
from appliances.cn_camera.synthetic import BallScene, generate
from eplcell.cli import cli

REAL = Path("/work/shared/recordings/dvxplorer_person_sample.aedat4")
HEADER2 = (b"#!AER-DAT2.0\r\n# This is a raw AE data file\r\n# AEChip: ch.unizh.ini.jaer.chip."
           b"retina.DVS128\r\n# End of ASCII Header\r\n")
HEADER3 = b"#!AER-DAT3.1\r\n#Format: RAW\r\n#Source 1: DVS128\r\n#!END-HEADER\r\n"


def dvs128_addr(x: int, y: int, on: bool) -> int:
    """jAER's DVS128: y bits 8-14, x bits 1-7, bit 0 clear for ON."""
    return (y << 8) | (x << 1) | (0 if on else 1)


def pol3(x: int, y: int, on: bool, valid: bool = True) -> int:
    """cAER polarity event: x bits 17-31, y bits 2-16, bit 1 ON, bit 0 valid."""
    return (x << 17) | (y << 2) | (int(on) << 1) | int(valid)


def packet3(etype: int, events: list[tuple[int, int]], overflow: int = 0, size: int = 8) -> bytes:
    head = struct.pack("<hhiiiiii", etype, 1, size, 4, overflow, len(events), len(events),
                       len(events))
    return head + b"".join(struct.pack("<Ii", d, t) for d, t in events)


def run(cmd: str, *args: str):
    return CliRunner().invoke(cli, [cmd, *args], catch_exceptions=False)


@pytest.fixture(scope="module")
def scene_events() -> np.ndarray:
    return generate(BallScene(duration_s=0.5, noise_hz=1.0, seed=4)).events


def test_aedat2_dvs128_golden_bytes(tmp_path):
    body = struct.pack(">IIIIIIII",
                       dvs128_addr(3, 100, True), 1000,
                       0x8000, 1500,  # an external (special) event: skipped, counted
                       dvs128_addr(127, 0, False), 2000,
                       dvs128_addr(64, 64, True), 2000)
    path = tmp_path / "g.aedat"
    path.write_bytes(HEADER2 + body)
    ev, r = read_events(path)
    assert ev.tolist() == [(1000, 3, 100, 1), (2000, 127, 0, -1), (2000, 64, 64, 1)]
    assert (r.width, r.height, r.sensor) == (128, 128, "dvs128")
    assert r.skips["special"] == 1 and r.dropped == 0


def test_aedat2_davis_golden_bytes_skip_aps_and_special(tmp_path):
    def dvs(x, y, on):
        return (y << 22) | (x << 12) | (int(on) << 11)
    body = struct.pack(">IIIIIIII",
                       dvs(345, 259, True), 10,
                       0x8000_0000 | (5 << 22) | (7 << 12) | 300, 11,  # an APS sample
                       0x400 | (5 << 22), 12,  # a special event (bit 10)
                       dvs(0, 1, False), 13)
    path = tmp_path / "d.aedat"
    path.write_bytes(b"#!AER-DAT2.0\r\n# AEChip: eu.seebetter.ini.dev.Davis346B\r\n" + body)
    ev, r = read_events(path)
    assert ev.tolist() == [(10, 345, 259, 1), (13, 0, 1, -1)]
    assert (r.width, r.height) == (346, 260) and r.skips["special"] == 2


def test_aedat2_timestamp_wrap_is_unwrapped(tmp_path):
    body = struct.pack(">IIIIII", dvs128_addr(1, 1, True), 0xFFFF_FF00,
                       dvs128_addr(2, 2, True), 0xFFFF_FFF0, dvs128_addr(3, 3, True), 0x10)
    path = tmp_path / "w.aedat"
    path.write_bytes(HEADER2 + body)
    ev, r = read_events(path)
    assert ev["t"].tolist() == [0xFFFF_FF00, 0xFFFF_FFF0, (1 << 32) + 0x10]
    assert r.skips.get("out_of_order", 0) == 0


def test_aedat31_golden_bytes(tmp_path):
    data = (packet3(1, [(pol3(10, 20, True), 5), (pol3(11, 21, False, valid=False), 6),
                        (pol3(12, 22, False), 7)], overflow=1)
            + packet3(0, [(0x5, 8)])  # a special packet: skipped by its size
            + packet3(1, [(pol3(127, 127, True), 9)], overflow=1))
    path = tmp_path / "g3.aedat"
    path.write_bytes(HEADER3 + data)
    ev, r = read_events(path)
    base = 1 << 31
    assert ev.tolist() == [(base + 5, 10, 20, 1), (base + 7, 12, 22, -1), (base + 9, 127, 127, 1)]
    assert (r.width, r.height) == (128, 128)
    assert r.skips == {"invalid": 1, "other_packets": 1, "out_of_order": 0}
    assert r.dropped == 1  # the invalid event


def _write(version: str, path, events, width: int, height: int, **aedat31) -> None:
    """AEDAT 2.0 through eplcell's writer (the .aedat default), 3.1 through aedat.py's."""
    if version == "2.0":
        write_events(path, events, width, height)
    else:
        aedat.write_aedat31(path, events, width, height, **aedat31)


@pytest.mark.parametrize("version", ["2.0", "3.1"])
def test_writer_round_trip(tmp_path, scene_events, version):
    path = tmp_path / f"rt{version}.aedat"
    _write(version, path, scene_events, 128, 128, packet=777)
    back, r = read_events(path)
    assert np.array_equal(back, scene_events) and r.dropped == 0
    assert aedat.sniff_version(path) == version


def test_davis_sized_writer_round_trip(tmp_path, scene_events):
    ev = scene_events.copy()
    ev["x"] = ev["x"] * 2 + 40
    for size in ((346, 260), (320, 240)):
        path = tmp_path / f"d{size[0]}.aedat"
        write_events(path, ev, *size)
        back, r = read_events(path)
        assert np.array_equal(back, ev) and (r.width, r.height) == size


@pytest.mark.parametrize("version", ["2.0", "3.1"])
def test_eplcell_ldsi_and_track_read_both(tmp_path, scene_events, version):
    src = tmp_path / f"in{version}.aedat"
    _write(version, src, scene_events, 128, 128)
    res = run("ldsi", str(src), "-o", str(tmp_path / "out.aedat"), "--preset", "low")
    assert res.exit_code == 0, res.output
    assert f"events in  {len(scene_events):,}" in res.output
    out, r = read_events(tmp_path / "out.aedat")  # the output is AEDAT 2.0 again
    assert 0 < len(out) < len(scene_events)
    csv = tmp_path / "pos.csv"
    res = run("track", str(src), "-o", str(csv), "--plot", str(tmp_path / "pos.png"),
              "--hot-learn-ms", "0")
    assert res.exit_code == 0, res.output
    rows = np.loadtxt(csv, delimiter=",", skiprows=1, ndmin=2)
    assert len(rows) > 100 and (tmp_path / "pos.png").stat().st_size > 10_000
    # the synthetic ball is ~5 px wide and moves at 200 px/s: each position is on it
    scene = generate(BallScene(duration_s=0.5, noise_hz=1.0, seed=4))
    c = scene.centre_at(rows[:, 0].astype(np.int64))
    assert np.median(np.hypot(rows[:, 1] - c[:, 0], rows[:, 2] - c[:, 1])) < 2.0


def test_truncated_files_are_read_up_to_the_cut_and_counted(tmp_path, scene_events):
    two = tmp_path / "t2.aedat"
    write_events(two, scene_events, 128, 128)
    raw = two.read_bytes()
    two.write_bytes(raw[:-5])  # the last record cut
    ev, r = read_events(two)
    assert len(ev) == len(scene_events) - 1 and r.skips["truncated_bytes"] == 3
    res = run("ldsi", str(two), "-o", str(tmp_path / "o.npy"))
    assert res.exit_code == 0 and "skipped    truncated bytes 3" in res.output
    three = tmp_path / "t3.aedat"
    aedat.write_aedat31(three, scene_events, 128, 128, packet=1000)
    three.write_bytes(three.read_bytes()[:-8 * 10 - 3])
    ev, r = read_events(three)
    assert len(ev) == len(scene_events) - 11 and r.skips["truncated_events"] == 11


def test_corrupt_and_foreign_files_give_one_line_errors(tmp_path):
    bad = tmp_path / "c.aedat"
    bad.write_bytes(HEADER3 + struct.pack("<hhiiiiii", 1, 1, 0, 4, 0, 5, 5, 5) + bytes(40))
    with pytest.raises(RecordingError, match="corrupt AEDAT 3.1 packet header at byte"):
        read_events(bad)
    res = CliRunner().invoke(cli, ["ldsi", str(bad), "-o", str(tmp_path / "o.npy")])
    assert res.exit_code == 1 and "corrupt AEDAT 3.1 packet header" in res.output
    assert "Traceback" not in res.output
    foreign = tmp_path / "f.aedat"
    foreign.write_bytes(b"PK\x03\x04 not an event file at all" * 10)
    res = CliRunner().invoke(cli, ["track", str(foreign), "-o", str(tmp_path / "p.csv")])
    assert res.exit_code == 1 and "not an AEDAT file" in res.output
    nohead = tmp_path / "n.aedat"
    nohead.write_bytes(b"#!AER-DAT3.1\r\n#Format: RAW\r\n")
    with pytest.raises(RecordingError, match="no #!END-HEADER"):
        read_events(nohead)


def test_out_of_order_events_are_dropped_and_counted(tmp_path):
    body = b"".join(struct.pack(">II", dvs128_addr(5, 5, True), t) for t in (10, 20, 15, 30, 5))
    path = tmp_path / "o.aedat"
    path.write_bytes(HEADER2 + body)
    ev, r = read_events(path)
    assert ev["t"].tolist() == [10, 20, 30] and r.skips["out_of_order"] == 2
    res = run("ldsi", str(path), "-o", str(tmp_path / "o.npy"))
    assert res.exit_code == 0 and "out of order 2" in res.output


def test_wrong_sensor_size_is_a_one_line_error(tmp_path, scene_events):
    path = tmp_path / "s.aedat"
    ev = scene_events.copy()
    ev["x"] = ev["x"] + 200  # beyond what the header's DVS128 holds
    write_events(path, ev, 346, 260)
    raw = path.read_bytes().replace(b"DAVIS346B", b"DAVIS240C")
    path.write_bytes(raw)
    res = CliRunner().invoke(cli, ["ldsi", str(path), "-o", str(tmp_path / "o.npy")])
    assert res.exit_code == 1 and "outside the 240×180 sensor" in res.output
    assert "Traceback" not in res.output


@pytest.mark.skipif(not REAL.exists(), reason=f"{REAL} absent (shared recordings)")
def test_a_real_recording_through_aedat_2_and_31(tmp_path):
    ev, r = read_events(REAL)
    for version in ("2.0", "3.1"):
        path = tmp_path / f"real{version}.aedat"
        _write(version, path, ev, r.width, r.height, sensor="DVXplorerLite")
        back, rb = read_events(path)  # µs since the epoch: 2.0 keeps them as an offset
        assert np.array_equal(back, ev) and (rb.width, rb.height) == (320, 240)
