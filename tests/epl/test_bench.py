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


def test_bench_bus_measures_every_variant_over_a_real_zenoh_link() -> None:
    """`eplcell bench bus`: real publisher and subscriber processes on loopback; every variant
    received samples and has a CPU figure (its size is the benchmark's business)."""
    from epltools.bench.bus import VARIANTS, command as bus_command
    from tests.helpers import free_port

    result = CliRunner().invoke(bus_command, ["--json", "--runs", "1", "--seconds", "3",
                                              "--rate", "200", "--port", str(free_port()),
                                              "--runtimes", "cell"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert len(report["rows"]) == 2 * len(VARIANTS)
    for row in report["rows"]:
        assert row["samples"] > 100 and row["cpu_us_per_sample"] > 0, row
        assert row["runtime"] == "cell"
    bad = CliRunner().invoke(bus_command, ["--rate", "0"])
    assert bad.exit_code == 2 and "rate" in bad.output
    bad = CliRunner().invoke(bus_command, ["--runtimes", "cell,tokio"])
    assert bad.exit_code == 2 and "tokio" in bad.output
