"""The command-line options every node process shares (the appliances and the bare nodes):
transport, interface, cycle, duration, status file, real-time set-up, logging."""
from __future__ import annotations

from typing import Callable

import click

from epl.runtime.process import open_node_transport
from epl.transport.base import Transport


_NODE_OPTIONS = [
    click.option("--transport", "kind", type=click.Choice(["raw", "udp"]), default="udp"),
    click.option("--iface", default=None, help="interface for --transport raw"),
    click.option("--udp-base", default="127.0.1.0", show_default=True,
                 help="--transport udp: node N listens on base + N, port 3819"),
    click.option("--cycle-us", type=click.IntRange(200, 100_000), default=1000),
    click.option("--duration", type=click.FloatRange(min=0.1), default=None),
    click.option("--status-file", type=click.Path(dir_okay=False), default=None),
    click.option("--rt", is_flag=True, help="SCHED_FIFO, mlockall, cpu_dma_latency"),
    click.option("--cpu", type=int, default=None),
    click.option("--log-level", default="info"),
]


def node_options(fn: Callable) -> Callable:
    """Decorate a click command with the shared node options (in this order)."""
    for opt in reversed(_NODE_OPTIONS):
        fn = opt(fn)
    return fn



def node_transport(kind: str, node_id: int, iface: str | None, members: tuple[int, ...],
                   udp_base: str = "127.0.1.0", cross_traffic: bool = False) -> Transport:
    """:func:`epl.runtime.process.open_node_transport`, with a bad option as a usage error."""
    try:
        return open_node_transport(kind, node_id, iface, members, udp_base, cross_traffic)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from None
