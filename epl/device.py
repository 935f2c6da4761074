"""A POWERLINK device: a node's cycle engine and its object dictionary, bound together
(SDO, PDO copy plans, NMT objects and error counters), and the one place where an application
attaches to the node (:meth:`CnDevice.attach`, :meth:`MnDevice.attach`).

The cycle engines (:mod:`epl.dll.mn`, :mod:`epl.dll.cn`) move bytes; this module is where the OD meets
them, as openPOWERLINK's PDO and SDO modules sit beside its DLL:

* CN: an SDO server on the OD (answers leave when the MN invites the CN); the IdentResponse
  reports 0x1020 VerifyConfiguration as it is; RPDO channel 0 copies
  the PReq payload into the OD, TPDO channel 0 builds the PRes payload from it after every PReq;
  0x1006 NMT_CycleLen_U32 and the 0x1C0B threshold follow SDO writes; 0x1F8C shows the NMT
  state; the DLL counters are mirrored into 0x1C0B.
* MN: an SDO client whose frames go through the MN's asynchronous slot; per CN one TPDO (its
  PReq payload) and one RPDO (its PRes payload) channel, found by NodeID_U8; the configuration
  of each identified CN (§7.4.2.2): NMT_CycleLen_U32 written by SDO before it is polled.
"""
from __future__ import annotations

import logging
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Callable

from epl.clock import mono_ns
from epl.constants import NODE_MN
from epl.dll.cn import CnConfig, CnHooks, ControlledNode
from epl.dll.mn import CnSpec, ManagingNode, MnConfig, MnHooks
from epl.nmt import Transition
from epl.od import ObjectDictionary
from epl.pdo import RxPdo, TxPdo
from epl.sdo.client import SdoClient
from epl.sdo.server import SdoServer
from epl.transport.base import Transport

log = logging.getLogger("epl.device")


@dataclass(frozen=True)
class CnAppHooks:
    """What a CN application gives its device (:meth:`CnDevice.attach`), all optional."""

    #: a valid RPDO (PReq with RD set, node OPERATIONAL) has been copied into the OD
    on_rpdo_data: Callable[[], None] | None = None
    #: the application's work, run by the node's loop whenever it may run without delaying the
    #: PRes (ControlledNode.app_may_run); True: TPDO objects changed, the PRes is re-packed
    step: Callable[[], bool] | None = None
    #: every NMT state change of the node
    on_transition: Callable[[Transition], None] | None = None
    #: descriptors that wake the node's loop (e.g. an eventfd: "data to work on")
    wake_fds: tuple[int, ...] = ()


class CnDevice:
    """One CN: its cycle engine (:attr:`cn`) bound to its OD (:attr:`od`)."""

    def __init__(self, transport: Transport, config: CnConfig, od: ObjectDictionary,
                 app: CnAppHooks = CnAppHooks()) -> None:
        self.od = od
        self.app = app
        self.sdo = SdoServer(od, self._queue_asnd, node_id=config.node_id)
        self.rpdo = RxPdo(od, 0)
        self.tpdo = TxPdo(od, 0)
        hooks = CnHooks(on_rpdo=self._on_rpdo, pack_tpdo=self._pack_tpdo, asnd=self.sdo,
                        on_transition=(self._on_transition,), wake_fds=app.wake_fds,
                        verify_configuration=self._verify_configuration if 0x1020 in od
                        else None)
        self.cn = cn = ControlledNode(transport, config, hooks)
        od.on_write(0x1006, 0, self._on_cycle_len)
        od.on_write(0x1C0B, 3, self._on_threshold)
        cn.cfg.cycle_us = int(od.get(0x1006))
        cn.cfg.soc_tolerance_us = max(int(od.get(0x1C14)) // 1000, cn.cfg.cycle_us)
        cn.set_cycle(cn.cfg.cycle_us)
        cn.counters.loss_of_soc.threshold = int(od.get(0x1C0B, 3))
        cn.cfg.pres_payload_size = self.tpdo.size
        cn.repack_tpdo()
        od.update(0x1F8C, 0, int(cn.state))

    def _verify_configuration(self) -> tuple[int, int]:
        """0x1020/1,2 as the MN last wrote them (the IdentResponse reports them)."""
        return int(self.od.get(0x1020, 1)), int(self.od.get(0x1020, 2))

    def attach(self, app: CnAppHooks) -> None:
        """Attach the application: once, before the node's loop starts (the appliance's
        declaration is the one place that calls it)."""
        self.app = app
        self.cn.t.wake_fds = app.wake_fds

    def _queue_asnd(self, frame) -> None:
        self.cn.queue_asnd(frame)

    def step(self) -> None:
        """The application's step, when the cycle allows it; re-packs the PRes if it says so."""
        fn = self.app.step
        if fn is not None and self.cn.app_may_run() and fn():
            self.cn.repack_tpdo()

    def _on_rpdo(self, payload: memoryview, rd: bool) -> None:
        if self.rpdo.unpack_from(payload) and rd and self.app.on_rpdo_data is not None:
            self.app.on_rpdo_data()

    def _pack_tpdo(self, view: memoryview) -> int:
        """TPDO channel 0's copy plan, straight into the PRes buffer."""
        n = self.tpdo.pack_into(view, 0)
        self.cn.cfg.pres_payload_size = n
        return n

    def _on_cycle_len(self, index: int, sub: int, value: int) -> None:
        log.info("CN %d: NMT_CycleLen_U32 = %d µs", self.cn.cfg.node_id, value)
        self.cn.set_cycle(int(value))

    def _on_threshold(self, index: int, sub: int, value: int) -> None:
        self.cn.counters.loss_of_soc.threshold = int(value)

    def _on_transition(self, tr: Transition) -> None:
        self.od.update(0x1F8C, 0, int(tr.new))
        if not hasattr(self, "cn"):  # the engine settles its reset states while it is built
            return
        c = self.cn.counters.loss_of_soc
        self.od.update(0x1C0B, 1, c.cumulative)
        self.od.update(0x1C0B, 2, c.count)
        if self.app.on_transition is not None:
            self.app.on_transition(tr)

    def sync_counters(self) -> None:
        """Mirror the DLL counters into the OD (called from the status thread, not the cycle)."""
        c = self.cn.counters.loss_of_soc
        self.od.update(0x1C0B, 1, c.cumulative)
        self.od.update(0x1C0B, 2, c.count)


@dataclass(frozen=True)
class MnAppHooks:
    """What the MN's application gives its device (:meth:`MnDevice.attach`)."""

    #: once per cycle, after the CNs' RPDOs are in the OD and before the PReq payloads are
    #: packed from it: the application's control step (fast: it runs inside the cycle)
    on_process_data: Callable[[], None] | None = None
    #: run that step right after this CN's PRes, inside the cycle, instead of after the cycle:
    #: the PReqs that follow in the same cycle then carry what the application made of it
    #: (the panel names the camera node, so a ball position reaches the drive one cycle sooner)
    process_after: int | None = None
    #: a CN identified, operational or lost: (node ID, what)
    on_cn_event: Callable[[int, str], None] | None = None


class MnDevice:
    """The MN: its cycle engine (:attr:`mn`) bound to its OD (:attr:`od`)."""

    def __init__(self, transport: Transport, cns: list[CnSpec], config: MnConfig,
                 od: ObjectDictionary, app: MnAppHooks = MnAppHooks()) -> None:
        self.od = od
        self.app = app
        self.sdo = SdoClient(NODE_MN, self._queue_asnd)
        hooks = MnHooks(configure=self._configure, on_asnd=self.sdo.handle,
                        on_asnd_sent=self.sdo.left,
                        after_slot=(self._after_slot,), on_cycle=(self._on_cycle,),
                        on_cn_event=(self._on_cn_event,))
        self.mn = mn = ManagingNode(transport, cns, config, hooks=hooks)
        self.tpdo: dict[int, TxPdo] = {}
        self.rpdo: dict[int, RxPdo] = {}
        for ch in range(len(mn.cns)):
            for cls, table in ((TxPdo, self.tpdo), (RxPdo, self.rpdo)):
                try:
                    pdo = cls(od, ch)
                except Exception:  # channel not declared
                    continue
                if pdo.node_id in mn.cns:
                    table[pdo.node_id] = pdo
        for node, pdo in self.tpdo.items():
            mn.cns[node].spec.preq_payload_size = pdo.size
            mn.set_preq_payload(node, pdo.pack())
        self._rpdo_seen: dict[int, int] = {}
        self._done_in_cycle = False

    def attach(self, app: MnAppHooks) -> None:
        """Attach the application: once, before the MN's loop starts."""
        self.app = app

    def _queue_asnd(self, frame) -> None:
        self.mn.queue_asnd(frame)

    def _configure(self, node: int) -> Future:
        """Configure a freshly identified CN (§7.4.2.2.1): its concise DCF from 0x1F22/node
        (a CDC loaded into the MN, epl.cdc), unless the CN reports the VerifyConfigurationDate/
        Time the MN expects (0x1F26/0x1F27 node, not 0), then the cycle length, as
        openPOWERLINK's configuration manager does; without a DCF the cycle length only."""
        writes = [(0x1006, 0, self.od.read_bytes(0x1006, 0))]
        dcf = self._dcf(node)
        if dcf:
            ident = self.mn.cns[node].ident
            expected = (int(self.od.get(0x1F26, node)), int(self.od.get(0x1F27, node)))
            got = ((ident.verify_configuration_date, ident.verify_configuration_time)
                   if ident is not None else (0, 0))
            if expected != (0, 0) and got == expected:
                log.info("CN %d: configuration %08X-%08X up to date, not downloaded", node,
                         *expected)
            else:
                log.info("CN %d: downloading its DCF (%d entries; it has %08X-%08X, expected "
                         "%08X-%08X)", node, len(dcf), *got, *expected)
                writes = list(dcf) + writes
        return sdo_download(self.sdo, node, writes)

    def _dcf(self, node: int) -> list[tuple[int, int, bytes]] | None:
        if 0x1F22 not in self.od:
            return None
        raw = self.od.get(0x1F22, node)
        if not raw:
            return None
        from epl.cdc import CdcError, decode

        try:
            return decode(bytes(raw))
        except CdcError as exc:
            log.error("CN %d: 0x1F22/%d is no concise DCF (%s); not downloaded", node, node, exc)
            return None

    def _on_cn_event(self, node: int, what: str) -> None:
        if what.startswith(("lost", "reset")):  # a new attempt: nothing late of the old one
            self.sdo.close(node)
        if self.app.on_cn_event is not None:
            self.app.on_cn_event(node, what)

    def _after_slot(self, node: int) -> None:
        if node == self.app.process_after:
            self._process_data(self.mn)
            self._done_in_cycle = True

    def _on_cycle(self, mn: ManagingNode) -> None:
        self.sdo.tick(mono_ns())
        if self._done_in_cycle:
            self._done_in_cycle = False
            return
        self._process_data(mn)

    def _process_data(self, mn: ManagingNode) -> None:
        for node, pdo in self.rpdo.items():
            v = mn.cns[node]
            if v.rpdo_t_ns != self._rpdo_seen.get(node):
                self._rpdo_seen[node] = v.rpdo_t_ns
                pdo.unpack_from(v.rpdo)
        if self.app.on_process_data is not None:
            self.app.on_process_data()
        payload = mn.preq_payload
        for node, pdo in self.tpdo.items():
            pdo.pack_into(payload[node], 0)  # straight into the prebuilt PReq


def sdo_download(sdo: SdoClient, node: int, writes: list[tuple[int, int, bytes]]) -> Future:
    """Write ``writes`` (index, sub, data) to ``node`` one after another; the future fails
    with the first write that fails (the rest is not sent), as a configuration manager does."""
    done: Future = Future()
    done.set_running_or_notify_cancel()
    items = iter(writes)

    def _next(prev: Future | None) -> None:
        if prev is not None and prev.exception() is not None:
            done.set_exception(prev.exception())
            return
        item = next(items, None)
        if item is None:
            done.set_result(None)
            return
        index, sub, data = item
        try:
            sdo.write(node, index, sub, data).add_done_callback(_next)
        except ValueError as exc:
            done.set_exception(exc)

    _next(None)
    return done
