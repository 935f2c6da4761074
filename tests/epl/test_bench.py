"""`eplcell bench codec` runs and reports every frame type (figures are not asserted: timing
targets are measured by the benchmark, never by tests)."""
from __future__ import annotations

import json

from click.testing import CliRunner

from epltools.bench.codec import CYCLIC, FRAMES, command


def test_bench_codec_json_has_every_frame_type_and_the_target() -> None:
    result = CliRunner().invoke(command, ["--json", "--calls", "3", "--batches", "5"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert set(report["frames"]) == set(FRAMES)
    for row in report["frames"].values():
        for op in ("fast_encode", "fast_encode_into", "fast_decode", "scapy_encode",
                   "scapy_decode"):
            assert 0 < row[op]["min_us"] <= row[op]["median_us"] <= row[op]["p99_us"]
    assert report["target"]["cyclic_frames"] == list(CYCLIC)


def test_bench_codec_table_and_bad_argument() -> None:
    runner = CliRunner()
    table = runner.invoke(command, ["--no-scapy", "--calls", "2", "--batches", "5"])
    assert table.exit_code == 0 and "PRes" in table.output and "target" in table.output
    bad = runner.invoke(command, ["--batches", "0"])
    assert bad.exit_code == 2 and "batches" in bad.output
