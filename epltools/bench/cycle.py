"""`eplcell bench cycle`: the Python work of one cycle, per node and per part, without I/O.

A node's CPU per cycle on the segment is its Python work, its system calls and what the kernel
does in its name (the bridge forwards a frame in the sender's context), and its wake-ups. This
benchmark measures the first alone, deterministically: the real engines (ControlledNode,
ManagingNode) and devices (CnDevice, MnDevice with their PDO plans and SDO layers) run over a
transport that hands them a cycle's frames from memory and takes their frames without sending,
hot in the caches, on one core. Per part, each measured as what it adds:

* CN: the SoC, the PReq answered (the prebuilt PRes leaves), the RPDO copied into the OD and the
  next TPDO packed into the PRes, the application's step (for the cell's CN appliances: the
  drive's CiA 402 model, the I/O node's program; none for a bare CN);
* MN: a whole cycle with N CNs answering at once (SoC, N PReq/PRes slots, the SoA, the boot-up's
  step, the process-data step with the PDO plans), per cycle and per CN.

Compare with the CPU per cycle on the segment (`eplcell bench segment`, `eplcell bench stacks`):
what is not here is system calls, the kernel's share and wake-ups (docs/BENCHMARKS.md, "Where a
cycle's time goes").
"""
from __future__ import annotations

import json
import statistics
import time
from collections import deque

import click

from epl import frames as fr
from epl.constants import NMTState as S
from epl.transport.base import Transport, TxFrame


class ScriptedTransport(Transport):
    """Frames from a queue in memory; sent frames counted (and answered by ``answer``)."""

    name = "scripted"

    def __init__(self, node_id: int, answer=None) -> None:
        super().__init__(node_id)
        self.queue: deque[memoryview] = deque()
        self.sent = 0
        self._answer = answer

    def fileno(self) -> int:
        return 0

    def _send(self, frame, dst) -> bool:
        self.sent += 1
        if self._answer is not None:
            self._answer(bytes(frame), self.queue)
        return True

    def send_tx(self, tx: TxFrame) -> None:
        self.sent += 1
        if self._answer is not None:
            self._answer(tx.pl[:tx.length], self.queue)

    def _recv_nowait(self):
        return None

    def next_frame(self):
        q = self.queue
        if q:
            self.rx_t_ns = time.time_ns()
            return q.popleft()
        return None

    def wait(self, timeout: float, wake: bool = True) -> None:
        pass

    def _close(self) -> None:
        pass


def _operational(cn) -> None:
    """Put a CN engine straight into OPERATIONAL (as NMTStartNode would)."""
    from epl.nmt import NmtEvent

    soc = memoryview(fr.SoC(net_time=1, relative_time=1).encode())
    cn._dispatch(soc, time.time_ns())  # NOT_ACTIVE -> PRE_OPERATIONAL_1
    cn._dispatch(soc, time.time_ns())  # -> PRE_OPERATIONAL_2
    cn.nmt.handle(NmtEvent.CMD_ENABLE_READY_TO_OPERATE)
    cn.nmt.handle(NmtEvent.CMD_START_NODE)
    assert cn.state == S.OPERATIONAL


def _cn_parts(layout_name: str | None, cycles: int) -> dict[str, float]:
    """µs per cycle of a CN: stack, + device (PDO), + application, hot."""
    from epl.device import CnDevice
    from epl.dll.cn import CnConfig, ControlledNode
    from epl.profiles import node_profile

    soc = memoryview(fr.SoC(net_time=1, relative_time=1).encode())

    def run(cn, step, preq) -> float:
        t = cn.t
        best = []
        for _ in range(5):
            t0 = time.perf_counter_ns()
            for _ in range(cycles):
                t.queue.append(soc)
                t.queue.append(preq)
                cn.poll(0.05)
                step()
            best.append((time.perf_counter_ns() - t0) / cycles / 1000)
        return statistics.median(best)

    node = 2 if layout_name == "drive" else 3 if layout_name == "io" else 1
    out: dict[str, float] = {}
    bare = ControlledNode(ScriptedTransport(node), CnConfig(node, cycle_us=1000))
    _operational(bare)
    preq0 = memoryview(fr.PReq(dst=node, rd=True, payload=bytes(36)).encode())
    out["stack"] = run(bare, lambda: None, preq0)
    if layout_name is None:
        od = node_profile(node).object_dictionary()
        dev = CnDevice(ScriptedTransport(node), CnConfig(node, cycle_us=1000), od)
        _operational(dev.cn)
        preq = memoryview(fr.PReq(dst=node, rd=True, payload=bytes(dev.rpdo.size or 4)).encode())
        out["stack + device"] = run(dev.cn, dev.step, preq)
        return out
    import importlib

    pd = importlib.import_module(f"appliances.cn_{layout_name}.process_data")
    od = pd.object_dictionary()
    od.set(0x1006, 0, 1000)
    dev = CnDevice(ScriptedTransport(node), CnConfig(node, cycle_us=1000), od)
    _operational(dev.cn)
    preq = memoryview(fr.PReq(dst=node, rd=True, payload=bytes(dev.rpdo.size)).encode())
    out["stack + device"] = run(dev.cn, dev.step, preq)
    if layout_name == "drive":
        from appliances.cn_drive.node import DriveNode

        app = DriveNode(dev)
    else:
        from appliances.cn_io.node import IoNode

        app = IoNode(dev)
    dev.attach(app.app_hooks())
    out["stack + device + application"] = run(dev.cn, dev.step, preq)
    return out


def _mn_parts(n_cns: int, cycles: int) -> dict[str, float]:
    """µs per cycle of the MN with ``n_cns`` bare CNs that answer at once, hot."""
    from epl.device import MnDevice
    from epl.dll.mn import CnBoot, CnSpec, MnConfig
    from epl.nmt import NmtEvent
    from epl.profiles import node_profile

    nodes = tuple(range(1, n_cns + 1))
    pres = {n: memoryview(fr.PRes(src=n, nmt_status=int(S.OPERATIONAL), rd=True,
                                  payload=bytes(36)).encode()) for n in nodes}

    def answer(frame, queue) -> None:
        if frame[0] & 0x7F == 0x03:  # a PReq: the CN's PRes is there at once
            queue.append(pres[frame[1]])

    od = node_profile("mn").object_dictionary()
    # no asynchronous service in the measured cycles (its wait for an answer would be spent
    # spinning here): StatusRequests far apart, error signalling initialised
    dev = MnDevice(ScriptedTransport(240, answer), [CnSpec(n) for n in nodes],
                   MnConfig(cycle_us=1000, status_request_interval=10**9), od)
    mn = dev.mn
    mn.nmt.handle(NmtEvent.BOOT_TIMEOUT)
    for ev in (NmtEvent.MANDATORY_CNS_IDENTIFIED, NmtEvent.MANDATORY_CNS_READY,
               NmtEvent.START_OPERATION):
        mn.nmt.handle(ev)
    for v in mn.cns.values():  # every CN booted and OPERATIONAL
        mn.boot.assume_operational(v)
        assert v.boot == CnBoot.OPERATIONAL
    t0m = time.monotonic_ns()
    best = []
    for _ in range(5):
        t0 = time.perf_counter_ns()
        for k in range(cycles):
            mn._cycle(t0m + k * 1_000_000, time.time_ns())
        best.append((time.perf_counter_ns() - t0) / cycles / 1000)
    us = statistics.median(best)
    return {"cycle": us, "per_cn": us / n_cns}


@click.command("cycle")
@click.option("--cycles", default=20_000, show_default=True)
@click.option("--cns", default="3,10,30", show_default=True,
              help="MN: the numbers of CNs to measure")
@click.option("--json", "as_json", is_flag=True)
def command(cycles: int, cns: str, as_json: bool) -> None:
    """Python work per cycle of each node kind, hot and without I/O (µs)."""
    try:
        ns = [int(n) for n in cns.split(",") if n.strip()]
    except ValueError:
        raise click.BadParameter(f"{cns!r}: numbers of CNs like 3,10,30", param_hint="--cns")
    if not ns or any(not 1 <= n <= 239 for n in ns):
        raise click.BadParameter("1..239 CNs", param_hint="--cns")
    out = {"cn_bare": _cn_parts(None, cycles), "cn_drive": _cn_parts("drive", cycles),
           "cn_io": _cn_parts("io", cycles),
           "mn": {str(n): _mn_parts(n, max(1000, cycles // n)) for n in ns}}
    if as_json:
        click.echo(json.dumps(out, indent=1))
        return
    for name in ("cn_bare", "cn_drive", "cn_io"):
        click.echo(f"{name:9s} " + ", ".join(f"{k} {v:.1f} µs" for k, v in out[name].items()))
    for n, v in out["mn"].items():
        click.echo(f"mn, {n:>3} CNs: {v['cycle']:.1f} µs a cycle, {v['per_cn']:.2f} µs per CN")
