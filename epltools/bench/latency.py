"""`eplcell bench latency`: analysis speed on a synthetic capture of N cycles.

The capture is synthesised once (not timed), then `analyse()` runs `--runs` times; the figures
are the median and worst wall time and the frame rate. The machine is shared: read tails
with care.
"""
from __future__ import annotations

import json
import statistics
import tempfile
import time
from pathlib import Path

import click


@click.command()
@click.option("--cycles", default=100_000, show_default=True, help="SoC cycles to synthesise.")
@click.option("--cns", default=2, show_default=True, help="CNs polled per cycle.")
@click.option("--runs", default=5, show_default=True)
@click.option("--file", "keep", type=click.Path(dir_okay=False),
              help="Write the capture here (and keep it) instead of a temporary file.")
@click.option("--json", "as_json", is_flag=True)
def command(cycles: int, cns: int, runs: int, keep: str | None, as_json: bool) -> None:
    """Time `eplcell latency`'s analysis over a synthetic capture."""
    from epltools.analysis import analyse, synth
    from epl.constants import NMTState

    with tempfile.TemporaryDirectory(prefix="latency-bench-") as tmp:
        path = Path(keep) if keep else Path(tmp) / "bench.pcap"
        tm = synth.cell_timing(cycles, nodes=tuple(range(1, cns + 1)), missing=0.001,
                               skip_slots=(cycles // 3,), status_every=10,
                               states=((0, NMTState.PRE_OPERATIONAL_2),
                                       (min(100, cycles - 1), NMTState.OPERATIONAL)))
        records = synth.write_capture(path, tm)
        size = path.stat().st_size
        times = []
        for _ in range(runs):
            t = time.perf_counter()
            report = analyse(path)
            times.append(time.perf_counter() - t)
    med = statistics.median(times)
    out = {"cycles": report.cycles.cycles, "records": records, "file_mb": round(size / 1e6, 1),
           "runs": runs, "median_s": round(med, 3), "max_s": round(max(times), 3),
           "min_s": round(min(times), 3), "frames_per_s": round(records / med)}
    if as_json:
        click.echo(json.dumps(out))
    else:
        click.echo(f"analyse: {out['cycles']} cycles, {records} frames ({out['file_mb']} MB): "
                   f"median {out['median_s']} s, max {out['max_s']} s over {runs} runs, "
                   f"{out['frames_per_s']:,} frames/s")
