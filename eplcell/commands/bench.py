"""`eplcell bench …`: benchmarks whose figures go into docs/BENCHMARKS.md.

Each benchmark registers itself as a subcommand here; the implementations live in epltools/bench/
(those that span several appliances, or the stack) or next to the one appliance they measure.
"""
from __future__ import annotations

import importlib

import click

#: benchmark name -> module defining a click command `command`
BENCHES: dict[str, str] = {
    "codec": "epltools.bench.codec",
    "segment": "eplcell.bench_segment",
    "plant": "epltools.bench.plant",
    "drive": "epltools.bench.drive",
    "latency": "epltools.bench.latency",
    "transport": "epltools.bench.transport",
    "pdo": "epltools.bench.pdo",
    "ldsi": "appliances.cn_camera.bench",
    "tracker": "appliances.cn_camera.bench_tracker",
    "vision": "epltools.bench.vision",
    "panel": "epltools.bench.panel",
}


class _LazyBench(click.Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(BENCHES)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        module = BENCHES.get(name)
        return importlib.import_module(module).command if module else None


@click.group(cls=_LazyBench)
def command() -> None:
    """Run a benchmark and print its figures (--json for machines)."""
