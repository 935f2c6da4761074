"""Bind a node's object dictionary to its cycle engine: SDO, PDO copy plans, NMT and counters.

The cycle engines (:mod:`epl.dll.mn`, :mod:`epl.dll.cn`) move bytes; this module is where the OD meets
them, as openPOWERLINK's PDO and SDO modules sit beside its DLL:

* CN: an SDO server on the OD (answers leave when the MN invites the CN); RPDO channel 0 copies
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

from epl.clock import mono_ns
from epl.dll.cn import ControlledNode
from epl.dll.mn import ManagingNode
from epl.nmt import Transition
from epl.od import ObjectDictionary
from epl.pdo import RxPdo, TxPdo
from epl.sdo.client import SdoClient
from epl.sdo.server import SdoServer

log = logging.getLogger("epl.device")


class CnDevice:
    """The OD side of one CN."""

    def __init__(self, cn: ControlledNode, od: ObjectDictionary) -> None:
        self.cn, self.od = cn, od
        self.sdo = SdoServer(od, cn.queue_asnd, node_id=cn.cfg.node_id)
        cn.sdo = self.sdo
        self.rpdo = RxPdo(od, 0)
        self.tpdo = TxPdo(od, 0)
        self._buf = bytearray(1490)
        cn.on_rpdo = self._on_rpdo
        cn.tpdo_source = self._tpdo
        cn.on_transition.append(self._on_transition)
        od.on_write(0x1006, 0, self._on_cycle_len)
        od.on_write(0x1C0B, 3, self._on_threshold)
        cn.cfg.cycle_us = int(od.get(0x1006))
        cn.cfg.soc_tolerance_us = max(int(od.get(0x1C14)) // 1000, cn.cfg.cycle_us)
        cn.set_cycle(cn.cfg.cycle_us)
        cn.counters.loss_of_soc.threshold = int(od.get(0x1C0B, 3))
        cn.cfg.pres_payload_size = self.tpdo.size
        cn.set_tpdo(self._tpdo())
        od.update(0x1F8C, 0, int(cn.state))
        #: set by the application: called after new RPDO data is in the OD
        self.on_rpdo_data: list = []

    def _on_rpdo(self, payload: memoryview, rd: bool) -> None:
        if self.rpdo.unpack_from(payload) and rd:
            for fn in self.on_rpdo_data:
                fn()

    def _tpdo(self) -> bytes:
        n = self.tpdo.pack_into(self._buf, 0)
        self.cn.cfg.pres_payload_size = n
        return bytes(self._buf[:n])

    def _on_cycle_len(self, index: int, sub: int, value: int) -> None:
        log.info("CN %d: NMT_CycleLen_U32 = %d µs", self.cn.cfg.node_id, value)
        self.cn.set_cycle(int(value))

    def _on_threshold(self, index: int, sub: int, value: int) -> None:
        self.cn.counters.loss_of_soc.threshold = int(value)

    def _on_transition(self, tr: Transition) -> None:
        self.od.update(0x1F8C, 0, int(tr.new))
        c = self.cn.counters.loss_of_soc
        self.od.update(0x1C0B, 1, c.cumulative)
        self.od.update(0x1C0B, 2, c.count)

    def sync_counters(self) -> None:
        """Mirror the DLL counters into the OD (called from the status thread, not the cycle)."""
        c = self.cn.counters.loss_of_soc
        self.od.update(0x1C0B, 1, c.cumulative)
        self.od.update(0x1C0B, 2, c.count)


class MnDevice:
    """The OD side of the MN."""

    def __init__(self, mn: ManagingNode, od: ObjectDictionary) -> None:
        self.mn, self.od = mn, od
        self.sdo = SdoClient(mn.node_id, mn.queue_asnd)
        mn.on_asnd = self.sdo.handle
        mn.configure = self._configure
        mn.on_cycle.append(self._on_cycle)
        mn.on_cn_event.append(self._on_cn_event)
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
        #: set by the application: called once per cycle after the RPDOs are in the OD
        self.on_process_data: list = []
        #: run the process-data step right after this CN's PRes, inside the cycle, instead of
        #: after the cycle: the PReqs that follow in the same cycle then carry what the
        #: application made of it. The panel sets the camera node here, so a ball position
        #: reaches the drive one cycle sooner (the drive's PReq follows the camera's PRes).
        self.process_after: int | None = None
        self._done_in_cycle = False
        mn.after_slot.append(self._after_slot)

    def _configure(self, node: int) -> Future:
        """Write the cycle length to the CN (§7.4.2.2.1, the CN's configuration)."""
        cycle = self.od.read_bytes(0x1006, 0)
        return self.sdo.write(node, 0x1006, 0, cycle)

    def _on_cn_event(self, node: int, what: str) -> None:
        if what.startswith("lost"):
            self.sdo.close(node)

    def _after_slot(self, node: int) -> None:
        if node == self.process_after:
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
        for fn in self.on_process_data:
            fn()
        for node, pdo in self.tpdo.items():
            mn.preq_payload[node] = pdo.pack()
