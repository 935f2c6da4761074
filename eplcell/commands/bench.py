"""`eplcell bench …`: benchmarks whose figures go into docs/BENCHMARKS.md.

Each benchmark registers itself as a subcommand here; the implementations live in epltools/bench/
(those that span several appliances, or the stack) or next to the one appliance they measure.
"""
from __future__ import annotations

import click

from eplcell.cli import LazyGroup

#: benchmark name -> module defining a click command `command`
BENCHES: dict[str, str] = {
    "codec": "epltools.bench.codec",
    "bus": "epltools.bench.bus",
    "stacks": "epltools.bench.stacks",
    "cycle": "epltools.bench.cycle",
    "segment": "eplcell.bench_segment",
    "live": "eplcell.bench_live",
    "plant": "epltools.bench.plant",
    "drive": "epltools.bench.drive",
    "latency": "epltools.bench.latency",
    "transport": "epltools.bench.transport",
    "pdo": "epltools.bench.pdo",
    "ldsi": "appliances.cn_camera.bench",
    "tracker": "appliances.cn_camera.bench_tracker",
    "vision": "epltools.bench.vision",
    "panel": "epltools.bench.panel",
    "motion": "epltools.bench.motion",
    "rests": "epltools.bench.rests",
    "scale": "epltools.bench.scale",
}


class _LazyBench(LazyGroup):
    modules = BENCHES


@click.group(cls=_LazyBench)
def command() -> None:
    """Run a benchmark and print its figures (--json for machines)."""
