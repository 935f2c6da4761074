"""`eplcell bench transport`: send -> echo -> recv round trips over each transport.

The echo runs in its own process (raw: in node 1's namespace of a fresh :class:`epltools.netns.Segment`,
the measuring side in the MN's; udp: on loopback; memory: a thread, there is no other way), so
the figure is what two appliances see: a PReq-sized frame out, the same frame back, through the
kernel twice. Reported per run: round trip (user send -> user recv, CLOCK_MONOTONIC), the wake-up
latency (kernel stamp of the reply -> recv returned) and the cost of one send() call, in µs.
"""
from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import click

from epl.clock import mono_ns, now_ns
from epl.transport import Group, Transport, open_transport
from epl.transport.memory import MemoryHub

ROOT = Path(__file__).resolve().parents[2]
MN, CN = 240, 1
KINDS = ("raw", "udp", "memory")


def echo(transport: Transport, stop: Callable[[], bool] = lambda: False) -> None:
    """Send every frame back to its sender until `stop()` (checked every 0.2 s)."""
    while not stop():
        r = transport.recv(0.2)
        if r is not None and r.src_node is not None:
            transport.send(r.frame, r.src_node)


def _pcts(values: list[float]) -> dict[str, float]:
    values = sorted(values)
    q = statistics.quantiles(values, n=100, method="inclusive")
    return {
        "p50": round(q[49], 1),
        "p90": round(q[89], 1),
        "p99": round(q[98], 1),
        "max": round(values[-1], 1),
    }


def measure(t: Transport, count: int, size: int, warmup: int = 200) -> dict[str, Any]:
    """`count` round trips of a `size`-octet frame from `t` to node CN and back."""
    frame = bytearray(size)
    frame[0:3] = bytes([0x03, CN, t.node_id])  # a PReq to the CN
    rtt, wake, send_cost, lost = [], [], [], 0
    gc.disable()
    try:
        for i in range(-warmup, count):
            frame[3:7] = (i & 0xFFFFFFFF).to_bytes(4, "little")
            t0 = mono_ns()
            t.send(frame, CN)
            t1 = mono_ns()
            while True:
                r = t.recv(1.0)
                if r is None or r.frame[3:7] == frame[3:7]:
                    break  # else a late reply to an earlier, lost frame
            t2, w2 = mono_ns(), now_ns()
            if i < 0:
                continue
            if r is None:
                lost += 1
                continue
            rtt.append((t2 - t0) / 1e3)
            wake.append((w2 - r.t_ns) / 1e3)
            send_cost.append((t1 - t0) / 1e3)
    finally:
        gc.enable()
    return {
        "count": count,
        "size": size,
        "lost": lost,
        "rtt_us": _pcts(rtt),
        "wake_us": _pcts(wake),
        "send_us": _pcts(send_cost),
    }


def fanout_cost(count: int = 5000) -> dict[str, Any]:
    """µs per send() over UDP: unicast vs. an SoC fanned out to 3 members (nobody listening)."""
    base = f"127.{200 + os.getpid() % 50}.255.0"
    with open_transport("udp", node_id=MN, base=base, members=(MN, 1, 2, 3)) as t:
        frame = bytes([0x01, 0xFF, MN]) + bytes(43)
        out = {}
        for label, dst in (("unicast", 1), ("soc_3_members", Group.SOC)):
            costs = []
            for _ in range(count):
                t0 = mono_ns()
                t.send(frame, dst)
                costs.append((mono_ns() - t0) / 1e3)
            out[label] = _pcts(costs)
        return out


@contextmanager
def _pair(kind: str) -> Iterator[Transport]:
    """The measuring transport of node MN, with node CN echoing somewhere else."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    if kind == "memory":
        with MemoryHub() as hub:
            mn, cn = hub.attach(MN), hub.attach(CN)
            done = threading.Event()
            th = threading.Thread(target=echo, args=(cn, done.is_set), daemon=True)
            th.start()
            try:
                yield mn
            finally:
                done.set()
                th.join(2)
        return
    if kind == "udp":
        base = f"127.{200 + os.getpid() % 50}.{os.getpid() % 250 + 1}.0"
        argv = [sys.executable, "-m", "epltools.bench.transport", "udp", str(CN), base]
        with open_transport("udp", node_id=MN, base=base, members=(MN, CN)) as mn:
            proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, text=True)
            try:
                assert proc.stdout.readline().strip() == "ready"
                yield mn
            finally:
                proc.terminate()
                proc.wait(5)
        return
    from epltools.netns import Segment

    with Segment(nodes=(MN, CN), prefix="eplbench") as seg:
        argv = [sys.executable, "-m", "epltools.bench.transport", "raw", str(CN), "epl0"]
        proc = seg.popen(CN, argv, env=env, stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready"
        with seg.inside(MN):
            mn = open_transport("raw", ifname="epl0", node_id=MN)
        with mn:
            yield mn


def run(kinds: tuple[str, ...], count: int, size: int, runs: int) -> dict[str, Any]:
    from epltools.netns import netns_unavailable_reason

    results: dict[str, Any] = {"machine": f"{os.cpu_count()} CPUs, shared", "kinds": {}}
    for kind in kinds:
        if kind == "raw" and (reason := netns_unavailable_reason()):
            results["kinds"][kind] = {"skipped": reason}
            continue
        per_run = []
        for _ in range(runs):
            with _pair(kind) as t:
                per_run.append(measure(t, count, size))
        results["kinds"][kind] = {"runs": per_run}
    results["udp_send_fanout"] = fanout_cost()
    return results


@click.command()
@click.option("--kind", "kinds", multiple=True, type=click.Choice(KINDS), help="default: all")
@click.option("--count", default=5000, show_default=True, type=click.IntRange(10))
@click.option("--size", default=64, show_default=True, type=click.IntRange(3, 1500))
@click.option("--runs", default=3, show_default=True, type=click.IntRange(1))
@click.option("--json", "as_json", is_flag=True, help="print one JSON document")
def command(kinds: tuple[str, ...], count: int, size: int, runs: int, as_json: bool) -> None:
    """Round trip send -> echo -> recv per transport (µs: p50/p90/p99/max)."""
    results = run(kinds or KINDS, count, size, runs)
    if as_json:
        click.echo(json.dumps(results, indent=2))
        return
    click.echo(f"transport round trips, {count} x {size} octets, {results['machine']}")
    for kind, res in results["kinds"].items():
        if "skipped" in res:
            click.echo(f"  {kind:6s} skipped: {res['skipped']}")
            continue
        for i, r in enumerate(res["runs"], 1):
            fmt = lambda d: "/".join(f"{d[k]:g}" for k in ("p50", "p90", "p99", "max"))  # noqa: E731
            click.echo(
                f"  {kind:6s} run {i}: rtt {fmt(r['rtt_us'])}  wake {fmt(r['wake_us'])}  "
                f"send {fmt(r['send_us'])}  lost {r['lost']}"
            )
    for label, d in results["udp_send_fanout"].items():
        click.echo(f"  udp send() {label}: p50 {d['p50']} p99 {d['p99']} µs")


def _echo_main(argv: list[str]) -> None:
    """The echo side, run as ``python -m epltools.bench.transport {raw IFNAME|udp BASE}``."""
    p = argparse.ArgumentParser(prog="epltools.bench.transport")
    p.add_argument("kind", choices=("raw", "udp"))
    p.add_argument("node", type=int)
    p.add_argument("where", help="raw: interface; udp: loopback base")
    a = p.parse_args(argv)
    if a.kind == "raw":
        t = open_transport("raw", ifname=a.where, node_id=a.node)
    else:
        t = open_transport("udp", node_id=a.node, base=a.where, members=(MN, a.node))
    with t:
        print("ready", flush=True)
        gc.disable()
        echo(t)


if __name__ == "__main__":
    _echo_main(sys.argv[1:])
