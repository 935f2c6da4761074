"""Run one POWERLINK node in its process: the set-up every node process shares (logging, GIL
switch interval, real-time), its stop conditions, and the loop of the MN or a CN with its
device (epl.device), status file and control socket. Every appliance starts its node through
:func:`run_mn` / :func:`run_cn`; see docs/DESIGN.md, "Node runtime".
"""
from __future__ import annotations

import gc
import logging
import os
import signal
import sys
from typing import Any, Callable

from epl.clock import mono_ns
from epl.device import CnDevice, MnDevice
from epl.dll.cn import CnConfig, ControlledNode, Identity
from epl.dll.mn import CnSpec, ManagingNode, MnConfig
from epl.od import ObjectDictionary
from epl.runtime.realtime import (
    CN_PRIORITY,
    apply_realtime,
    disable_transparent_hugepages,
    set_timer_slack,
)
from epl.runtime.status import MnStatus, StatusWriter, cn_snapshot
from epl.transport.base import ALL_GROUPS, Group, Transport, open_transport

log = logging.getLogger("epl.runtime")


def identity_from_od(od: ObjectDictionary) -> Identity:
    """What a CN says in its IdentResponse, read from its 0x1000/0x1018/0x1008."""
    return Identity(device_type=int(od.get(0x1000)), vendor_id=int(od.get(0x1018, 1)),
                    product_code=int(od.get(0x1018, 2)), revision_number=int(od.get(0x1018, 3)),
                    serial_number=int(od.get(0x1018, 4)),
                    host_name=str(od.get(0x1008)).replace("eplcell ", "").replace("_", "-"))


def cn_specs_from_od(od: ObjectDictionary, nodes: tuple[int, ...]) -> list[CnSpec]:
    """The MN's expectation of each CN, from 0x1F81, 0x1F84..0x1F88 (0: not checked), 0x1F92
    and 0x1C09."""
    specs = []
    for n in nodes:
        specs.append(CnSpec(
            n, mandatory=bool(int(od.get(0x1F81, n)) & 0x08),
            device_type=int(od.get(0x1F84, n)), vendor_id=int(od.get(0x1F85, n)),
            product_code=int(od.get(0x1F86, n)), revision_number=int(od.get(0x1F87, n)),
            serial_number=int(od.get(0x1F88, n)),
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
            raise ValueError("--transport raw needs --iface")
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
    raise ValueError(f"unknown transport {kind!r} (raw, udp)")


class Stopper:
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


def setup_process(log_level: str, rt: bool, cpu: int | None,
                  priority: int = CN_PRIORITY) -> None:
    logging.basicConfig(level=getattr(logging, log_level.upper()),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    set_timer_slack(1)
    disable_transparent_hugepages()  # also without --rt: khugepaged stalls a core either way
    # The cycle thread shares the GIL with side threads (status writer, zenoh callbacks, the
    # panel's Modbus server). CPython lets a running thread keep the GIL for the switch
    # interval (5 ms by default) before handing it over: a cycle thread woken by its PRes
    # would wait that long. 100 µs bounds the wait at a small cost to the side threads.
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    if rt:
        enter_realtime(cpu, priority)


def enter_realtime(cpu: int | None, priority: int = CN_PRIORITY) -> None:
    """SCHED_FIFO, mlockall, cpu_dma_latency (epl.runtime.realtime), logged. A process with
    heavy start-up work (compiling or loading kernels) enters it after that work: at FIFO 80 the
    camera's 1-2 s of numba cache loading starved the plant (FIFO 70), which fell up to 2 s
    behind real time and did not catch up in a loaded cell (docs/BENCHMARKS.md, "The plant's
    stalls")."""
    log.info("%s", apply_realtime(priority, cpu=cpu))


def freeze_heap() -> None:
    """Move every object start-up made (numba's, zenoh's, numpy's, the dictionary's) out of
    the garbage collector's generations (gc.freeze), so no collection in the loop scans them:
    a full collection over a camera node's ~130,000 start-up objects holds the GIL for 75-90 ms,
    80 cycles, and such passes ran during start-up (docs/BENCHMARKS.md, "The garbage
    collector"). Nothing is collected here (that would be the same pause); start-up's garbage
    stays (the passes of start-up found next to none)."""
    gc.freeze()


def profiled(fn: Callable[[], None]) -> None:
    """Run the node's loop; under cProfile when ``EPLCELL_PROFILE`` names a file prefix (the
    stats go to ``<prefix>.<pid>``: ``python -m pstats`` reads them). docs/BENCHMARKS.md,
    "Where a cycle's time goes", uses it."""
    path = os.environ.get("EPLCELL_PROFILE")
    if not path:
        fn()
        return
    import cProfile

    prof = cProfile.Profile()
    try:
        prof.runcall(fn)
    finally:
        prof.dump_stats(f"{path}.{os.getpid()}")


def run_mn(device: MnDevice, *, duration: float | None, status_file: str | None,
           control: str | None = None) -> dict:
    """The MN's loop until SIGTERM/SIGINT or `duration`: status file and control socket beside."""
    mn = device.mn
    stop = Stopper(duration)
    snapshots = MnStatus(mn)
    status = StatusWriter(status_file, snapshots.live, final=snapshots.complete)
    status.start()
    server = None
    if control:
        from epl.runtime.control import ControlServer

        server = ControlServer(control, device)
        server.start()
    freeze_heap()
    try:
        profiled(lambda: mn.run(stop))
    finally:
        if server:
            server.stop()
        status.stop()
        mn.t.close()
    return snapshots.complete()


def run_cn(device: CnDevice, *, duration: float | None, status_file: str | None) -> dict:
    """The CN's loop until SIGTERM/SIGINT or `duration`: frames, then the application's step
    whenever it may run (CnDevice.step); the status file beside."""
    cn = device.cn
    stop = Stopper(duration)
    status = StatusWriter(status_file, lambda: cn_snapshot(cn))
    status.start()
    poll, step = cn.poll, device.step

    def loop() -> None:
        while not stop():
            poll(0.05)
            step()
    freeze_heap()
    try:
        profiled(loop)
    finally:
        status.stop()
        cn.t.close()
    return cn_snapshot(cn)


