"""A CN swarm: many bare POWERLINK CNs in one process (`python -m epltools.swarm`).

POWERLINK allows 239 CNs on a segment. A process per bare CN costs a Python interpreter each
(some 30 MiB, its own wake-ups and scheduling), so the MN's scaling could not be measured
beyond a handful of nodes on a small machine. The swarm hosts N of them in one process, each
still a device of its own on the wire:

* every CN is the stack's: :class:`epl.device.CnDevice` (its OD, SDO server, PDO plans) over
  :class:`epl.dll.cn.ControlledNode` over its own :class:`epl.transport.raw.RawTransport`, with
  its node ID, its own interface and its own MAC (02:45:50:4C:00:NN); it boots through the MN's
  NMT and SDO as a separate process would (IdentResponse, StatusResponse, configuration SDO);
* :class:`SwarmSegment` gives them that wire: one network namespace holding one veth end per
  CN (``cn<N>``), each plugged into the segment's bridge (port ``n<N>``), beside the MN's
  namespace of :class:`epltools.netns.Segment`;
* one loop waits on all N ports with one ``epoll``. A port becomes readable only for frames its
  kernel filter lets in (its PReq, an SoA inviting it, an ASnd to it or to all:
  :func:`epl.transport.raw.cn_slot_filter`); SoCs queue on each port's deferred socket and are
  read when the CN next runs. So the swarm wakes about once per PReq, as N processes would
  wake once each, and each wake runs exactly the CN that has work (``ControlledNode.poll``);
* a CN's loss-of-SoC watchdog runs inside its poll: a sweep, once a cycle, polls each CN in an
  isochronous state that read no SoC since the last sweep (the MN stopped or no longer sends
  it PReqs), so a CN still falls back to PRE_OPERATIONAL_1 when the SoC is lost.

What it does not emulate: the CNs share one thread, so a frame for one CN waits while another
CN's frame is handled. The MN polls one CN at a time and waits for its PRes before the next
PReq, so only one PReq is outstanding at any time and this costs nothing in the isochronous
phase; asynchronous frames (NMT commands to all) are handled one CN after the other.

Over POWERLINK/UDP (``--transport udp``) each CN gets its own socket on base + N; the MN's
multicast is then one datagram per member.
"""
from __future__ import annotations

import contextlib
import functools
import logging
import os
import select
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import click

from epl.clock import mono_ns
from epl.constants import NODE_MN, NMTState
from epl.device import CnAppHooks, CnDevice
from epl.dll.cn import CnConfig
from epl.nmt import Transition
from epl.transport.base import Group, Transport, check_node_id
from epl.transport.raw import format_mac, node_mac
from epltools.netns import (
    BRIDGE_IFNAME,
    NETNS_DIR,
    Host,
    NodeKey,
    Segment,
    _ip,
    _remove_netns,
    enter_netns,
)

log = logging.getLogger("epltools.swarm")
S = NMTState
#: each CN's receive ring (and its SoC ring): 64 frames, tens of cycles of its own traffic; the
#: default 4 MiB per port would pin 450 MiB of kernel memory for 100 CNs
SWARM_RCVBUF = 1 << 17
#: a swarm CN's interface in the swarm namespace, and its bridge port
SWARM_IFNAME = "cn{n}"
SWARM_PORT = "n{n}"
_ISOCHRONOUS = frozenset({S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE, S.OPERATIONAL, S.STOPPED})
#: a sweep polls a CN whose SoC watchdog fell behind at most this many times (one gap cycle each)
_SWEEP_CATCH_UP = 8


def parse_nodes(text: str) -> tuple[int, ...]:
    """``1-10,17,110``: distinct CN node IDs 1..239 (ranges inclusive), in the order given."""
    nodes: list[int] = []
    for item in (t.strip() for t in text.split(",") if t.strip()):
        lo, dash, hi = item.partition("-")
        try:
            first, last = int(lo), int(hi) if dash else int(lo)
        except ValueError:
            raise ValueError(f"{item!r} is not a node ID or a range like 1-10") from None
        if first > last:
            raise ValueError(f"{item!r}: an empty range")
        nodes.extend(range(first, last + 1))
    if not nodes:
        raise ValueError("no node IDs given")
    bad = [n for n in nodes if not 1 <= n <= 239]
    if bad:
        raise ValueError(f"CN node IDs are 1..239, got {bad[0]}")
    if len(set(nodes)) != len(nodes):
        raise ValueError("node IDs must be distinct")
    return tuple(nodes)


# -- the wire ------------------------------------------------------------------------------------
class SwarmSegment(Segment):
    """A :class:`~epltools.netns.Segment` (its own nodes, e.g. the MN, one namespace each) plus a
    swarm namespace in which every CN of ``swarm`` has its own veth end ``cn<N>`` with its MAC,
    plugged into the bridge as port ``n<N>``.

    ``host(n)`` of a swarm CN names the swarm namespace and the CN's interface, so ``popen``,
    ``inside`` and ``netns_path`` work for it as for any node; the swarm CNs get no IPv4
    address (they speak POWERLINK only). The swarm namespace is named like the others
    (``<run_id>-sw``): it is removed on close, and by ``cleanup_stale`` once its creator is gone.
    """

    def __init__(self, nodes: Iterable[int] = (NODE_MN,), swarm: Iterable[int] = (),
                 **kwargs) -> None:
        super().__init__(nodes, **kwargs)
        self.swarm_netns = f"{self.run_id}-sw"
        self.swarm: tuple[int, ...] = tuple(check_node_id(n) for n in swarm)
        clash = set(self.swarm) & set(self.hosts)
        if clash or len(set(self.swarm)) != len(self.swarm):
            raise ValueError(f"swarm nodes must be distinct and not among the segment's own: "
                             f"{sorted(clash) or self.swarm}")
        self.swarm_hosts: dict[int, Host] = {
            n: Host(n, self.swarm_netns, node_mac(n), "", SWARM_PORT.format(n=n),
                    SWARM_IFNAME.format(n=n)) for n in self.swarm}

    def host(self, node: NodeKey) -> Host:
        h = self.swarm_hosts.get(node) if isinstance(node, int) else None
        return h if h is not None else super().host(node)

    def _build(self) -> None:
        super()._build()
        if not self.swarm:
            return
        _ip([], [f"netns add {self.swarm_netns}"])
        if not self._ipv6:
            with enter_netns(os.path.join(NETNS_DIR, self.swarm_netns)):
                for scope in ("all", "default"):
                    with open(f"/proc/sys/net/ipv6/conf/{scope}/disable_ipv6", "w") as f:
                        f.write("1")
        bridge, inside = [], ["link set lo up"]
        for h in self.swarm_hosts.values():
            bridge += [f"link add {h.port} type veth peer name {h.ifname} netns {h.netns}",
                       f"link set {h.port} master {BRIDGE_IFNAME} up"]
            inside += [f"link set {h.ifname} address {format_mac(h.mac)}",
                       f"link set {h.ifname} up"]
        _ip(["-n", self.bridge_netns], bridge)
        _ip(["-n", self.swarm_netns], inside)

    def close(self) -> None:
        owner = self._open and os.getpid() == self._owner
        super().close()  # stops the processes, removes the bridge (and with it every veth)
        if owner:
            _remove_netns([self.swarm_netns])


# -- the nodes -----------------------------------------------------------------------------------
@dataclass
class SwarmBoot:
    """How the swarm's CNs booted (CLOCK_MONOTONIC ns), from their NMT transitions: the MN's
    first IdentRequest to each (it leaves NOT_ACTIVE), the moment all were first OPERATIONAL
    together, and which are OPERATIONAL now."""

    count: int
    preop1_ns: dict[int, int] = field(default_factory=dict)
    operational_ns: dict[int, int] = field(default_factory=dict)
    operational: set[int] = field(default_factory=set)
    all_operational_ns: int = 0

    def on_transition(self, node: int, tr: Transition) -> None:
        now = mono_ns()
        if tr.new == S.PRE_OPERATIONAL_1:
            self.preop1_ns.setdefault(node, now)
        if tr.new == S.OPERATIONAL:
            self.operational.add(node)
            self.operational_ns.setdefault(node, now)
            if len(self.operational) == self.count and not self.all_operational_ns:
                self.all_operational_ns = now
        elif tr.old == S.OPERATIONAL:
            self.operational.discard(node)

    @property
    def boot_s(self) -> float | None:
        """From the first IdentRequest to all CNs OPERATIONAL (None: not yet)."""
        if not self.all_operational_ns or not self.preop1_ns:
            return None
        return (self.all_operational_ns - min(self.preop1_ns.values())) / 1e9


@dataclass
class SwarmNode:
    """One CN of the swarm."""

    device: CnDevice
    #: its soc_received at the last sweep
    soc_seen: int = 0


def open_port(kind: str, node_id: int, *, iface: str = SWARM_IFNAME,
              members: tuple[int, ...] = (), udp_base: str = "127.0.1.0",
              rcvbuf: int = SWARM_RCVBUF) -> Transport:
    """A swarm CN's POWERLINK port: what ``epl.runtime.process.open_node_transport`` gives a
    bare CN (kernel slot filter, SoC on a deferred socket; no PRes group), with a small ring."""
    from epl.transport.base import open_transport

    if kind == "raw":
        from epl.transport.raw import SOC_ONLY_FILTER, cn_slot_filter

        return open_transport("raw", ifname=iface.format(n=node_id), node_id=node_id,
                              groups=(Group.SOC, Group.SOA, Group.ASND),
                              kernel_filter=cn_slot_filter(node_id, soc=False),
                              deferred_filter=SOC_ONLY_FILTER, rcvbuf=rcvbuf)
    if kind == "udp":
        from epl.runtime.process import open_node_transport

        return open_node_transport("udp", node_id, None, members or (NODE_MN, node_id),
                                   udp_base)
    raise ValueError(f"unknown transport {kind!r} (raw, udp)")


class Swarm:
    """N bare CNs, one epoll over their ports (see the module docstring)."""

    def __init__(self, ports: Mapping[int, Transport], cycle_us: int,
                 loss_threshold: int | None = None) -> None:
        from epl.runtime.process import identity_from_od
        from epltools.bare_node import bare_cn_dictionary

        self.cycle_us = cycle_us
        self.nodes: dict[int, SwarmNode] = {}
        self.boot = SwarmBoot(len(ports))
        for n, port in ports.items():
            od = bare_cn_dictionary(n)
            od.set(0x1006, 0, cycle_us)
            if loss_threshold is not None:
                od.set(0x1C0B, 3, loss_threshold)
            cfg = CnConfig(n, cycle_us=cycle_us, identity=identity_from_od(od))
            hooks = CnAppHooks(on_transition=functools.partial(self.boot.on_transition, n))
            self.nodes[n] = SwarmNode(CnDevice(port, cfg, od, hooks))
        #: epoll returns, and CNs polled by the sweep (their watchdog, no frame)
        self.wakeups = 0
        self.sweep_polls = 0

    @classmethod
    def open(cls, nodes: Iterable[int], kind: str, cycle_us: int, *,
             iface: str = SWARM_IFNAME, udp_base: str = "127.0.1.0",
             members: tuple[int, ...] = (), loss_threshold: int | None = None,
             rcvbuf: int = SWARM_RCVBUF) -> Swarm:
        nodes = tuple(nodes)
        members = members or (NODE_MN, *nodes)
        ports: dict[int, Transport] = {}
        try:
            for n in nodes:
                ports[n] = open_port(kind, n, iface=iface, members=members, udp_base=udp_base,
                                     rcvbuf=rcvbuf)
            return cls(ports, cycle_us, loss_threshold)
        except BaseException:
            for p in ports.values():
                p.close()
            raise

    def run(self, should_stop: Callable[[], bool]) -> None:
        """Until ``should_stop()``: wait on every port at once; poll the CN whose port has a
        frame; once a cycle, sweep the watchdogs."""
        ep = select.epoll()
        polls: dict[int, Callable[[float], None]] = {}
        for node in self.nodes.values():
            cn = node.device.cn
            fd = cn.t.fileno()
            polls[fd] = cn.poll
            ep.register(fd, select.EPOLLIN)
        cyc = self.cycle_us * 1000
        next_sweep = mono_ns() + cyc
        wait = ep.poll
        try:
            while not should_stop():
                left = next_sweep - mono_ns()
                events = wait(left / 1e9 if left > 0 else 0.0)
                self.wakeups += 1
                for fd, _ in events:
                    polls[fd](0.0)
                now = mono_ns()
                if now >= next_sweep:
                    behind = (now - next_sweep) // cyc + 1
                    self._sweep(min(behind, _SWEEP_CATCH_UP))
                    next_sweep += behind * cyc
        finally:
            ep.close()

    def _sweep(self, cycles: int) -> None:
        """Poll each isochronous CN that read no SoC since the last sweep (its watchdog counts
        one gap cycle per poll: ``cycles`` polls catch up with the cycles gone by)."""
        iso = _ISOCHRONOUS
        for node in self.nodes.values():
            cn = node.device.cn
            seen = cn.counters.soc_received
            if seen == node.soc_seen and cn.nmt.state in iso:
                for _ in range(cycles):
                    cn.poll(0.0)
                self.sweep_polls += cycles
            node.soc_seen = cn.counters.soc_received

    def snapshot(self) -> dict:
        """Each CN's state, counters and boot times, and the swarm's totals (JSON-able)."""
        boot = self.boot
        nodes = {}
        states: dict[str, int] = {}
        totals: dict[str, int] = {}
        for n, node in list(self.nodes.items()):
            cn = node.device.cn
            c = cn.counters
            row = {"state": cn.state.name, "preq_received": c.preq_received,
                   "pres_sent": c.pres_sent, "preq_stale": c.preq_stale,
                   "soc_received": c.soc_received, "asnd_sent": c.asnd_sent,
                   "frames_undecodable": c.frames_undecodable, "resets": c.resets,
                   "loss_of_soc_signalled": c.loss_of_soc.signalled,
                   "preop1_ns": boot.preop1_ns.get(n, 0),
                   "operational_ns": boot.operational_ns.get(n, 0)}
            nodes[n] = row
            states[row["state"]] = states.get(row["state"], 0) + 1
            for k, v in row.items():
                if k not in ("state", "preop1_ns", "operational_ns"):
                    totals[k] = totals.get(k, 0) + v
        return {"role": "swarm", "pid": os.getpid(), "cycle_us": self.cycle_us,
                "count": len(nodes), "states": states, "totals": totals,
                "boot_s": boot.boot_s, "wakeups": self.wakeups, "sweep_polls": self.sweep_polls,
                "nodes": nodes}

    def close(self) -> None:
        for node in self.nodes.values():
            with contextlib.suppress(Exception):
                node.device.cn.t.close()


# -- the command ---------------------------------------------------------------------------------
def _nodes_option(ctx: click.Context, param: click.Parameter, text: str) -> tuple[int, ...]:
    try:
        return parse_nodes(text)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None


@click.command("swarm")
@click.option("--nodes", required=True, callback=_nodes_option,
              help="CN node IDs, e.g. 1-100 or 1,2,3,17")
@click.option("--transport", "kind", type=click.Choice(["raw", "udp"]), default="raw",
              show_default=True)
@click.option("--iface", default=SWARM_IFNAME, show_default=True,
              help="raw: each CN's interface ({n} is its node ID; SwarmSegment's naming)")
@click.option("--udp-base", default="127.0.1.0", show_default=True,
              help="udp: node N listens on base + N, port 3819")
@click.option("--cycle-us", type=click.IntRange(200, 100_000), default=1000, show_default=True)
@click.option("--loss-threshold", type=click.IntRange(0, 10_000), default=None,
              help="override 0x1C0B/3 of every CN (DS 301 default: 15)")
@click.option("--duration", type=click.FloatRange(min=0.1), default=None)
@click.option("--status-file", type=click.Path(dir_okay=False), default=None,
              help="the swarm's state as JSON, a few times a second")
@click.option("--rt", is_flag=True, help="SCHED_FIFO, mlockall, cpu_dma_latency")
@click.option("--cpu", type=int, default=None)
@click.option("--log-level", default="warning", show_default=True)
def command(nodes: tuple[int, ...], kind: str, iface: str, udp_base: str, cycle_us: int,
            loss_threshold: int | None, duration: float | None, status_file: str | None,
            rt: bool, cpu: int | None, log_level: str) -> None:
    """Run N bare CNs in this process until SIGTERM/SIGINT or --duration."""
    from epl.runtime.process import Stopper, profiled, setup_process
    from epl.runtime.status import StatusWriter

    if kind == "raw" and len(nodes) > 1 and "{n}" not in iface:
        raise click.BadParameter("several CNs need an interface each: put {n} in it",
                                 param_hint="--iface")
    setup_process(log_level, rt, cpu)
    try:
        swarm = Swarm.open(nodes, kind, cycle_us, iface=iface, udp_base=udp_base,
                           loss_threshold=loss_threshold)
    except (OSError, ValueError) as exc:
        raise click.ClickException(f"cannot open the swarm's ports: {exc}") from None
    stop = Stopper(duration)
    status = StatusWriter(status_file, swarm.snapshot)
    status.start()
    log.info("swarm of %d CNs (%s) running", len(nodes), kind)
    try:
        profiled(lambda: swarm.run(stop))
    finally:
        status.stop()
        swarm.close()


def main() -> None:
    """``python -m epltools.swarm``: errors are one line and an exit code, never a traceback."""
    import sys

    try:
        command(standalone_mode=False)
    except click.UsageError as exc:
        click.echo(f"epltools.swarm: error: {exc.format_message()}", err=True)
        sys.exit(exc.exit_code)
    except click.ClickException as exc:
        click.echo(f"epltools.swarm: {exc.format_message()}", err=True)
        sys.exit(exc.exit_code)
    except (KeyboardInterrupt, click.Abort):
        sys.exit(130)


if __name__ == "__main__":
    main()
