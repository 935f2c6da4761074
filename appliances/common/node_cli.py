"""The command-line options the cell's processes share, declared once: every node's (transport,
interface, cycle, duration, status file, real-time set-up, logging), the MN's (its CNs, their
PRes timeout and loss threshold, the control socket), a CN's (the segment, its loss threshold)
and the zenoh endpoints. The appliances and the bare nodes (epltools/bare_node.py) take them
from here, so the same option means the same thing on every node (docs/DESIGN.md, "Node
runtime").

Each group comes with a frozen dataclass that a command builds from its keyword arguments
(:meth:`NodeOptions.take`), so the code behind the command line gets typed options.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, TypeVar

import click

from appliances.common import bus
from epl.od import ObjectDictionary
from epl.runtime.realtime import CN_PRIORITY, MN_PRIORITY
from epl.transport.base import Transport

O = TypeVar("O", bound="NodeOptions")


def endpoints(ctx: click.Context, param: click.Parameter, value: tuple[str, ...]) -> list[str]:
    """click callback: zenoh endpoints like tcp/127.0.0.1:7447."""
    for ep in value:
        if "/" not in ep or ":" not in ep:
            raise click.BadParameter(f"{ep!r} is not a zenoh endpoint like tcp/127.0.0.1:7447")
    return list(value)


def _node_ids(what: str, *, cns_only: bool) -> Callable[[click.Context, click.Parameter, str],
                                                          tuple[int, ...]]:
    def parse(ctx: click.Context, param: click.Parameter, text: str) -> tuple[int, ...]:
        try:
            nodes = tuple(int(n) for n in text.split(",") if n.strip())
        except ValueError:
            raise click.BadParameter(f"{text!r}: give node IDs like {what}") from None
        if cns_only and (not nodes or any(not 1 <= n <= 239 for n in nodes)
                         or len(set(nodes)) != len(nodes)):
            raise click.BadParameter(f"{text!r}: distinct CN node IDs 1..239")
        return nodes
    return parse


def _decorate(fn: Callable, options: list[Callable]) -> Callable:
    for opt in reversed(options):
        fn = opt(fn)
    return fn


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
    return _decorate(fn, _NODE_OPTIONS)


@dataclass(frozen=True)
class NodeOptions:
    """Every node's options (:func:`node_options`)."""

    kind: str
    iface: str | None
    udp_base: str
    cycle_us: int
    duration: float | None
    status_file: str | None
    rt: bool
    cpu: int | None
    log_level: str
    #: its SCHED_FIFO priority with --rt (epl.runtime.realtime: the MN above the CNs)
    rt_priority: ClassVar[int] = CN_PRIORITY

    @classmethod
    def take(cls: type[O], kwargs: dict[str, Any], **given: Any) -> O:
        """The options out of a command's keyword arguments (removed from ``kwargs``, so what
        is left is the command's own); ``given`` fills fields the command line lacks."""
        names = [f.name for f in dataclasses.fields(cls)]
        return cls(**{n: given[n] if n in given else kwargs.pop(n) for n in names})

    def setup_process(self, *, realtime: bool = True) -> None:
        """The set-up every node process shares (epl.runtime.process.setup_process);
        ``realtime=False`` leaves real time for :meth:`enter_realtime`, after start-up work."""
        from epl.runtime.process import setup_process  # the plant and the PC need only endpoints

        setup_process(self.log_level, self.rt and realtime, self.cpu, self.rt_priority)

    def enter_realtime(self) -> None:
        """With --rt: real time now (epl.runtime.process.enter_realtime)."""
        if self.rt:
            from epl.runtime.process import enter_realtime

            enter_realtime(self.cpu, self.rt_priority)

    def transport(self, node_id: int, members: tuple[int, ...],
                  cross_traffic: bool = False) -> Transport:
        """The node's POWERLINK port (epl.runtime.process.open_node_transport); a bad option
        is a usage error."""
        from epl.runtime.process import open_node_transport

        try:
            return open_node_transport(self.kind, node_id, self.iface, members, self.udp_base,
                                       cross_traffic)
        except ValueError as exc:
            raise click.UsageError(str(exc)) from None


class CnList(tuple):
    """The MN's CN node IDs (a tuple of ints), with the foreign devices among them:
    ``foreign[n]`` is the (vendor, product) to expect of node n, None for any identity."""

    foreign: dict[int, tuple[int, int] | None]

    def __new__(cls, nodes: tuple[int, ...],
                foreign: dict[int, tuple[int, int] | None] | None = None) -> "CnList":
        self = super().__new__(cls, nodes)
        self.foreign = dict(foreign or {})
        return self


def parse_cns(text: str) -> CnList:
    """`1,2,3,110=any,5=0x12:0x34`: CN node IDs; N=any (a foreign device, identity not
    checked) or N=VENDOR:PRODUCT (a foreign device with that identity)."""
    nodes: list[int] = []
    foreign: dict[int, tuple[int, int] | None] = {}
    for item in (t.strip() for t in text.split(",") if t.strip()):
        node_s, eq, ident = item.partition("=")
        try:
            node = int(node_s, 0)
            if eq:
                if ident == "any":
                    foreign[node] = None
                else:
                    vendor, product = ident.split(":")
                    foreign[node] = (int(vendor, 0), int(product, 0))
        except ValueError:
            raise click.BadParameter(f"{item!r}: give N, N=any or N=VENDOR:PRODUCT",
                                     param_hint="--cns") from None
        nodes.append(node)
    if not nodes or any(not 1 <= n <= 239 for n in nodes) or len(set(nodes)) != len(nodes):
        raise click.BadParameter(f"{text!r}: distinct CN node IDs 1..239", param_hint="--cns")
    return CnList(tuple(nodes), foreign)


_MN_OPTIONS = [
    node_options,
    click.option("--cns", default="1,2,3", show_default=True,
                 callback=lambda ctx, param, text: parse_cns(text),
                 help="node IDs of the CNs; N=any (no identity check) or N=VENDOR:PRODUCT "
                      "for a foreign device"),
    click.option("--pres-timeout-us", type=click.IntRange(50, 100_000), default=None,
                 help="override 0x1F92 for every CN"),
    click.option("--loss-threshold", type=click.IntRange(0, 10_000), default=None,
                 help="override 0x1C09 for every CN (DS 301 default: 15)"),
    click.option("--control", type=click.Path(dir_okay=False), default=None,
                 help="UNIX socket for `eplcell sdo` and friends"),
    click.option("--cdc", type=click.Path(dir_okay=False, exists=True), default=None,
                 help="boot from this CDC (mnobd.cdc): its CNs, cycle, PRes timeouts and each "
                      "CN's DCF"),
]


def mn_options(fn: Callable) -> Callable:
    """The node options + the MN's: --cns, --pres-timeout-us, --loss-threshold, --control,
    --cdc."""
    return _decorate(fn, _MN_OPTIONS)


def cell_pres_timeout_us(cycle_us: int, rt: bool) -> int | None:
    """The cell's PRes timeout (0x1F92) when none is given, or None for the profile's (400 µs).

    Without real-time priorities a CN's answer waits for an ordinary task's wake-up: p50
    ~200-250 µs, p99 1-2 ms on the 2-core machine. At 2 ms and 400 µs the MN counted 9-15 %
    of the camera's PRes as lost and dropped it 9-52 times in 30 s; at 900 µs (45 % of the
    cycle, at most 1.2 ms) 0-1 times, a late answer costing a skipped cycle instead
    (docs/BENCHMARKS.md, "Without root"). Below 2 ms there is no room for it: three answers
    already fill most of a 1 ms cycle, and 450 µs skipped more cycles without fewer drops.
    """
    if rt or cycle_us < 2000:
        return None
    return min(1200, cycle_us * 45 // 100)


@dataclass(frozen=True)
class MnOptions(NodeOptions):
    """The MN's options (:func:`mn_options`)."""

    rt_priority: ClassVar[int] = MN_PRIORITY

    cns: CnList
    pres_timeout_us: int | None
    loss_threshold: int | None
    control: str | None
    cdc: str | None

    def configure(self, od: ObjectDictionary, *, keep_pdo: bool = False) -> "MnOptions":
        """Write the options into the MN's dictionary: the cycle, what to expect of foreign
        CNs (0x1F84..0x1F88; not mandatory), the CDC's configuration when one is given
        (``keep_pdo``: the MN keeps its own PDO channels, as the panel does), and per CN the
        PRes timeout (0x1F92) and the loss threshold (0x1C09) where given. Returns the
        options in effect (a CDC brings its CN list and its cycle)."""
        opts = self
        od.set(0x1006, 0, self.cycle_us)
        for n, ident in self.cns.foreign.items():
            vendor, product = ident if ident else (0, 0)
            for index, v in ((0x1F84, 0), (0x1F85, vendor), (0x1F86, product), (0x1F87, 0),
                             (0x1F88, 0)):
                od.set(index, n, v)
            od.set(0x1F81, n, int(od.get(0x1F81, n)) & ~0x08 | 0x8000_0007)
        if self.cdc:
            from epl.cdc import CdcError, load_into_mn

            try:
                nodes = load_into_mn(od, self.cdc, keep_pdo=keep_pdo)
            except (CdcError, OSError) as exc:
                raise click.ClickException(f"--cdc: {exc}") from None
            if keep_pdo and set(nodes) != set(self.cns):
                raise click.UsageError(f"--cdc assigns CNs {','.join(map(str, nodes))}: give "
                                       "the same in --cns")
            opts = dataclasses.replace(self, cns=CnList(tuple(nodes), self.cns.foreign),
                                       cycle_us=int(od.get(0x1006)))
        for n in opts.cns:
            if self.pres_timeout_us is not None:
                od.set(0x1F92, n, self.pres_timeout_us * 1000)
            if self.loss_threshold is not None:
                od.set(0x1C09, n, self.loss_threshold)
        return opts

    def with_cell_pres_timeout(self) -> "MnOptions":
        """The options of the cell's MN: without real time, the PRes timeout of
        :func:`cell_pres_timeout_us`, unless --pres-timeout-us or a CDC gives one. The panel
        applies it, so `eplcell up` and compose get the same timeout."""
        if self.pres_timeout_us is not None or self.cdc:
            return self
        return dataclasses.replace(self, pres_timeout_us=cell_pres_timeout_us(self.cycle_us,
                                                                              self.rt))

    def mn_transport(self) -> Transport:
        return self.transport(240, (240, *self.cns))


_CN_OPTIONS = [
    node_options,
    click.option("--members", default="240,1,2,3", show_default=True,
                 callback=_node_ids("240,1,2,3", cns_only=False),
                 help="--transport udp: the segment's node IDs"),
    click.option("--loss-threshold", type=click.IntRange(0, 10_000), default=None,
                 help="override 0x1C0B/3 (DS 301 default: 15)"),
]


def cn_options(fn: Callable) -> Callable:
    """The node options + a CN's: --members, --loss-threshold."""
    return _decorate(fn, _CN_OPTIONS)


@dataclass(frozen=True)
class CnOptions(NodeOptions):
    """A CN's options (:func:`cn_options`; ``node_id`` from --node-id or the declaration)."""

    node_id: int
    members: tuple[int, ...]
    loss_threshold: int | None

    def configure(self, od: ObjectDictionary) -> None:
        """Write the options into the CN's dictionary: the cycle and the loss threshold."""
        od.set(0x1006, 0, self.cycle_us)
        if self.loss_threshold is not None:
            od.set(0x1C0B, 3, self.loss_threshold)

    def cn_transport(self) -> Transport:
        return self.transport(self.node_id, self.members)


_ZENOH_OPTIONS = [
    click.option("--zenoh-connect", multiple=True, default=[bus.PLANT_ENDPOINT], show_default=True,
                 callback=endpoints, help="zenoh endpoint to connect to, the plant's (repeatable)"),
    click.option("--zenoh-listen", multiple=True, default=[], callback=endpoints,
                 help="zenoh endpoint to listen on (repeatable; default: zenoh's own)"),
]


def zenoh_options(fn: Callable) -> Callable:
    """--zenoh-connect, --zenoh-listen (an appliance's session, appliances.common.bus)."""
    return _decorate(fn, _ZENOH_OPTIONS)


@dataclass(frozen=True)
class ZenohOptions:
    """Where an appliance's zenoh session connects and listens (:func:`zenoh_options`)."""

    zenoh_connect: tuple[str, ...]
    zenoh_listen: tuple[str, ...]

    @classmethod
    def take(cls, kwargs: dict[str, Any]) -> "ZenohOptions":
        return cls(tuple(kwargs.pop("zenoh_connect")), tuple(kwargs.pop("zenoh_listen")))

    def open_session(self) -> object:
        """The session (listen nowhere given: zenoh's default); a refused endpoint is a
        one-line error."""
        try:
            return bus.open_session(listen=list(self.zenoh_listen) or None,
                                    connect=list(self.zenoh_connect))
        except Exception as exc:  # zenoh refuses an endpoint it cannot parse or bind
            raise click.ClickException(f"zenoh session: {exc}") from None
