"""Run one POWERLINK node as its own process: `python -m epl.node mn|cn ...`.

The appliances start their node through :func:`run_mn` / :func:`run_cn` with their own
application hooks; this module also serves a bare node for the segment tests. A node writes
its state and counters as JSON to ``--status-file`` (atomically, a few times a second) so the
orchestrator can show a live status line without touching the cycle.
"""
from __future__ import annotations

import json
import logging
import os
import signal
import sys
import threading
import time
from dataclasses import asdict, is_dataclass
from typing import Any, Callable

import click

from epl.clock import mono_ns
from epl.cn import CnConfig, ControlledNode, Identity
from epl.mn import CnSpec, ManagingNode, MnConfig
from epl.rt import apply_realtime, set_timer_slack
from epl.binding import CnBinding, MnBinding
from epl.od import ObjectDictionary
from epl.profiles import node_profile
from epl.transport.base import ALL_GROUPS, Group, Transport, open_transport

log = logging.getLogger("epl.node")

def identity_from_od(od: ObjectDictionary) -> Identity:
    """What a CN says in its IdentResponse, read from its 0x1000/0x1018/0x1008."""
    return Identity(device_type=int(od.get(0x1000)), vendor_id=int(od.get(0x1018, 1)),
                    product_code=int(od.get(0x1018, 2)), revision_number=int(od.get(0x1018, 3)),
                    serial_number=int(od.get(0x1018, 4)),
                    host_name=str(od.get(0x1008)).replace("eplcell ", "").replace("_", "-"))


def cn_specs_from_od(od: ObjectDictionary, nodes: tuple[int, ...]) -> list[CnSpec]:
    """The MN's expectation of each CN, from 0x1F81, 0x1F85/0x1F86, 0x1F92 and 0x1C09."""
    specs = []
    for n in nodes:
        specs.append(CnSpec(
            n, mandatory=bool(int(od.get(0x1F81, n)) & 0x08),
            vendor_id=int(od.get(0x1F85, n)), product_code=int(od.get(0x1F86, n)),
            pres_timeout_us=max(1, int(od.get(0x1F92, n)) // 1000),
            loss_pres_threshold=int(od.get(0x1C09, n))))
    return specs


def open_node_transport(kind: str, node_id: int, iface: str | None,
                        members: tuple[int, ...], udp_base: str = "127.0.1.0",
                        cross_traffic: bool = False) -> Transport:
    """The node's POWERLINK port. The MN hears every PRes; a CN joins the PRes group only
    when it consumes cross traffic (``cross_traffic``): otherwise every other CN's PRes would
    wake it for nothing, three times a cycle in this cell. On raw Ethernet such a CN also gets
    the kernel filter of :func:`epl.transport.raw.cn_slot_filter` (a bridge floods multicast
    whatever a port joined)."""
    mn = node_id == 240
    groups = ALL_GROUPS if (mn or cross_traffic) else (Group.SOC, Group.SOA, Group.ASND)
    if kind == "raw":
        if not iface:
            raise click.UsageError("--transport raw needs --iface")
        from epl.transport.raw import SOC_ONLY_FILTER, cn_slot_filter
        if mn or cross_traffic:
            return open_transport("raw", ifname=iface, node_id=node_id, groups=groups)
        return open_transport("raw", ifname=iface, node_id=node_id, groups=groups,
                              kernel_filter=cn_slot_filter(node_id, soc=False),
                              deferred_filter=SOC_ONLY_FILTER)
    if kind == "udp":
        # the senders' fan-out lists: who is in each group
        pres_members = tuple(members) if cross_traffic else (240,)
        per_group = {g: tuple(members) for g in (*ALL_GROUPS, Group.BROADCAST)}
        per_group[Group.PRES] = pres_members
        return open_transport("udp", node_id=node_id, members=per_group, base=udp_base)
    raise click.BadParameter(f"unknown transport {kind!r} (raw, udp)")


def _jsonable(obj: Any) -> Any:
    if is_dataclass(obj):
        return {k: _jsonable(v) for k, v in asdict(obj).items()}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    return obj


class StatusWriter:
    """Writes a JSON status file every `period_s` from a side thread (never from the cycle)."""

    def __init__(self, path: str | None, snapshot: Callable[[], dict], period_s: float = 0.25):
        self.path, self.snapshot, self.period = path, snapshot, period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True) if path else None

    def start(self) -> None:
        if self._thread:
            self._thread.start()

    def _loop(self) -> None:
        while not self._stop.wait(self.period):
            self.write()

    def write(self) -> None:
        if not self.path:
            return
        try:
            data = json.dumps(self.snapshot())
        except RuntimeError:  # a dict changed size under us: next time
            return
        tmp = f"{self.path}.tmp"
        with open(tmp, "w") as f:
            f.write(data)
        os.replace(tmp, self.path)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(2.0)  # its write and this last one share the temporary file
        self.write()


def mn_snapshot(mn: ManagingNode) -> dict:
    return {
        "node": mn.node_id, "role": "mn", "state": mn.state.name,
        "counters": _jsonable(mn.counters),
        "cns": {n: {"state": v.state.name, "boot": v.boot.name, "pres_received": v.pres_received,
                    "pres_missed": v.pres_missed, "lost": v.lost_count,
                    "loss_pres_cumulative": v.loss_pres.cumulative,
                    "pres_latency_us": mn.pres_latency_ns[n].summary()}
                for n, v in mn.cns.items()},
    }


def cn_snapshot(cn: ControlledNode) -> dict:
    c = cn.counters
    return {"node": cn.cfg.node_id, "role": "cn", "state": cn.state.name,
            "counters": {"preq_received": c.preq_received, "pres_sent": c.pres_sent,
                         "preq_stale": c.preq_stale,
                         "soc_received": c.soc_received, "asnd_sent": c.asnd_sent,
                         "frames_undecodable": c.frames_undecodable, "resets": c.resets,
                         "loss_of_soc_cumulative": c.loss_of_soc.cumulative,
                         "loss_of_soc_signalled": c.loss_of_soc.signalled},
            "transport": _jsonable(cn.t.counters)}


class _Stopper:
    """SIGTERM/SIGINT and --duration end the loop cleanly."""

    def __init__(self, duration: float | None) -> None:
        self.flag = False
        self.end = mono_ns() + int(duration * 1e9) if duration else None
        signal.signal(signal.SIGTERM, self._set)
        signal.signal(signal.SIGINT, self._set)

    def _set(self, *_: Any) -> None:
        self.flag = True

    def __call__(self) -> bool:
        return self.flag or (self.end is not None and mono_ns() >= self.end)


GIL_SWITCH_INTERVAL_S = 100e-6


def _setup(log_level: str, rt: bool, cpu: int | None) -> None:
    logging.basicConfig(level=getattr(logging, log_level.upper()),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    set_timer_slack(1)
    # The cycle thread shares the GIL with side threads (status writer, zenoh callbacks, the
    # panel's Modbus server). CPython lets a running thread keep the GIL for the switch
    # interval (5 ms by default) before handing it over: a cycle thread woken by its PRes
    # would wait that long. 100 µs bounds the wait at a small cost to the side threads.
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    if rt:
        log.info("%s", apply_realtime(cpu=cpu))


def run_mn(transport: Transport, cns: list[CnSpec], config: MnConfig, *, duration: float | None,
           status_file: str | None, od: ObjectDictionary | None = None,
           control: str | None = None,
           setup: Callable[[ManagingNode, MnBinding | None], None] | None = None) -> dict:
    mn = ManagingNode(transport, cns, config)
    binding = MnBinding(mn, od) if od is not None else None
    if setup:
        setup(mn, binding)
    stop = _Stopper(duration)
    status = StatusWriter(status_file, lambda: mn_snapshot(mn))
    status.start()
    server = None
    if control and binding is not None:
        from epl.control import ControlServer

        server = ControlServer(control, binding)
        server.start()
    try:
        mn.run(stop)
    finally:
        if server:
            server.stop()
        status.stop()
        transport.close()
    return mn_snapshot(mn)


def run_cn(transport: Transport, config: CnConfig, *, duration: float | None,
           status_file: str | None, od: ObjectDictionary | None = None,
           setup: Callable[[ControlledNode, CnBinding | None], None] | None = None,
           idle: Callable[[ControlledNode], None] | None = None) -> dict:
    cn = ControlledNode(transport, config)
    binding = CnBinding(cn, od) if od is not None else None
    if setup:
        setup(cn, binding)
    stop = _Stopper(duration)
    status = StatusWriter(status_file, lambda: cn_snapshot(cn))
    status.start()
    try:
        while not stop():
            cn.poll(0.05)
            if idle and cn.app_may_run():
                idle(cn)
    finally:
        status.stop()
        transport.close()
    return cn_snapshot(cn)


_common = [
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


def common(fn: Callable) -> Callable:
    for opt in reversed(_common):
        fn = opt(fn)
    return fn


@click.group()
def cli() -> None:
    """Run one bare POWERLINK node."""


@cli.command("mn")
@common
@click.option("--cns", default="1,2,3", help="node IDs of the CNs")
@click.option("--pres-timeout-us", type=click.IntRange(50, 100_000), default=None,
              help="override 0x1F92 for every CN")
@click.option("--loss-threshold", type=click.IntRange(0, 10_000), default=None,
              help="override 0x1C09 for every CN (DS 301 default: 15)")
@click.option("--control", type=click.Path(dir_okay=False), default=None,
              help="UNIX socket for `eplcell sdo` and friends")
def mn_cmd(kind, iface, udp_base, cycle_us, duration, status_file, rt, cpu, log_level, cns,
           pres_timeout_us, loss_threshold, control) -> None:
    _setup(log_level, rt, cpu)
    nodes = tuple(int(n) for n in cns.split(",") if n)
    od = node_profile("mn").object_dictionary()
    od.set(0x1006, 0, cycle_us)
    for n in nodes:
        if pres_timeout_us is not None:
            od.set(0x1F92, n, pres_timeout_us * 1000)
        if loss_threshold is not None:
            od.set(0x1C09, n, loss_threshold)
    t = open_node_transport(kind, 240, iface, (240, *nodes), udp_base)
    run_mn(t, cn_specs_from_od(od, nodes), MnConfig(cycle_us=cycle_us), duration=duration,
           status_file=status_file, od=od, control=control)


@cli.command("cn")
@common
@click.option("--node-id", type=click.IntRange(1, 239), required=True)
@click.option("--members", default="240,1,2,3")
@click.option("--loss-threshold", type=click.IntRange(0, 10_000), default=None,
              help="override 0x1C0B/3 (DS 301 default: 15)")
def cn_cmd(kind, iface, udp_base, cycle_us, duration, status_file, rt, cpu, log_level, node_id,
           members, loss_threshold) -> None:
    _setup(log_level, rt, cpu)
    try:
        profile = node_profile(node_id)
    except KeyError:  # a CN the cell does not know: the standard communication objects only
        from epl.profiles import IDENTITIES, NodeProfile, cn_communication

        ident = IDENTITIES["camera"]
        profile = NodeProfile(f"cn{node_id}", node_id, ident,
                              tuple(cn_communication(node_id, ident)))
    od = profile.object_dictionary()
    od.set(0x1006, 0, cycle_us)
    if loss_threshold is not None:
        od.set(0x1C0B, 3, loss_threshold)
    t = open_node_transport(kind, node_id, iface, tuple(int(n) for n in members.split(",")),
                            udp_base)
    cfg = CnConfig(node_id, cycle_us=cycle_us, identity=identity_from_od(od))
    run_cn(t, cfg, duration=duration, status_file=status_file, od=od)


if __name__ == "__main__":
    cli()
