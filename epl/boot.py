"""The MN's boot-up of its CNs (DS 301 §7.4.2), apart from the MN's cycle engine.

The cycle engine (:mod:`epl.dll.mn`) moves frames; this module decides what the MN asks of each
CN while it boots: identify it (IdentResponse checked against the expected identity), configure
it (the device's SDO download), then NMTEnableReadyToOperate and NMTStartNode as the CN reports
PRE_OPERATIONAL_2 and READY_TO_OPERATE, and the MN's own NMT steps (NMT_MT3..MT5) once every
mandatory CN is that far. The engine calls it at fixed points only: :meth:`BootUp.step` once per
cycle after the asynchronous phase, :meth:`BootUp.on_ident` / :meth:`BootUp.on_status` for each
IdentResponse / StatusResponse from a CN.
"""
from __future__ import annotations

import logging
from enum import Enum, auto
from typing import TYPE_CHECKING

from epl import frames as fr
from epl.constants import NMTCommandId, NMTState
from epl.nmt import NmtEvent

if TYPE_CHECKING:
    from epl.dll.mn import CnView, ManagingNode

log = logging.getLogger("epl.dll.mn")
S = NMTState
_STATES = frozenset(int(s) for s in NMTState)


class CnBoot(Enum):
    """Where the MN is in booting one CN (the MN's view, §7.4.2)."""

    UNIDENTIFIED = auto()
    CONFIGURING = auto()  # identity checked; the configuration (SDO) is under way
    IDENTIFIED = auto()  # identified and configured: in the isochronous list
    OPERATIONAL = auto()
    LOST = auto()


class BootUp:
    """The boot-up of every CN of one MN."""

    def __init__(self, mn: "ManagingNode") -> None:
        self.mn = mn

    # -- frames from a CN ---------------------------------------------------------------------
    def on_ident(self, view: "CnView", ident: fr.IdentResponse) -> None:
        spec = view.spec
        view.state = NMTState(ident.nmt_status) if ident.nmt_status in _STATES else view.state
        if view.boot != CnBoot.UNIDENTIFIED:
            return
        if (spec.vendor_id and ident.vendor_id != spec.vendor_id) or (
                spec.product_code and ident.product_code != spec.product_code):
            log.error("CN %d identity mismatch: vendor 0x%08X product 0x%08X, expected "
                      "0x%08X 0x%08X", spec.node_id, ident.vendor_id, ident.product_code,
                      spec.vendor_id, spec.product_code)
            return
        view.ident = ident
        view.loss_pres.count = 0
        log.info("CN %d identified (%s, state %s)", spec.node_id, ident.host_name or "?",
                 view.state.name)
        configure = self.mn.hooks.configure
        fut = configure(spec.node_id) if configure is not None else None
        if fut is None:
            self._configured(view)
            return
        view.boot = CnBoot.CONFIGURING
        view.config_future = fut

    def on_status(self, view: "CnView", frame: fr.StatusResponse) -> None:
        view.state = NMTState(frame.nmt_status) if frame.nmt_status in _STATES else view.state
        view.rs = frame.rs

    # -- once per cycle -----------------------------------------------------------------------
    def _configured(self, view: "CnView") -> None:
        view.boot = CnBoot.IDENTIFIED
        view.config_future = None
        for fn in self.mn.hooks.on_cn_event:
            fn(view.spec.node_id, "identified")

    def _check_configuring(self) -> None:
        for v in self.mn.cns.values():
            fut = v.config_future
            if v.boot != CnBoot.CONFIGURING or fut is None or not fut.done():
                continue
            exc = fut.exception()
            if exc is None:
                log.info("CN %d configured", v.spec.node_id)
                self._configured(v)
            else:
                log.error("CN %d configuration failed: %s; identifying it again",
                          v.spec.node_id, exc)
                v.boot = CnBoot.UNIDENTIFIED
                v.config_future = None

    def step(self) -> None:
        """The boot-up's work of one cycle (after the asynchronous phase)."""
        mn = self.mn
        self._check_configuring()
        st = mn.nmt.state
        mandatory = [v for v in mn.cns.values() if v.spec.mandatory]
        if st == S.PRE_OPERATIONAL_1:
            if all(v.boot in (CnBoot.IDENTIFIED, CnBoot.OPERATIONAL) for v in mandatory):
                mn.nmt.handle(NmtEvent.MANDATORY_CNS_IDENTIFIED)
            return
        if st not in (S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE, S.OPERATIONAL):
            return
        for v in mn.cns.values():
            if v.boot in (CnBoot.UNIDENTIFIED, CnBoot.CONFIGURING):
                continue
            if (v.state == S.PRE_OPERATIONAL_2
                    and v.commanded != NMTCommandId.NMT_ENABLE_READY_TO_OPERATE):
                mn.send_nmt_command(v.spec.node_id, NMTCommandId.NMT_ENABLE_READY_TO_OPERATE)
                v.commanded = NMTCommandId.NMT_ENABLE_READY_TO_OPERATE
            elif (v.state == S.READY_TO_OPERATE and st != S.PRE_OPERATIONAL_2
                  and v.commanded != NMTCommandId.NMT_START_NODE):
                mn.send_nmt_command(v.spec.node_id, NMTCommandId.NMT_START_NODE)
                v.commanded = NMTCommandId.NMT_START_NODE
            elif v.state == S.OPERATIONAL and v.boot != CnBoot.OPERATIONAL:
                v.boot = CnBoot.OPERATIONAL
                for fn in mn.hooks.on_cn_event:
                    fn(v.spec.node_id, "operational")
            elif v.state in (S.PRE_OPERATIONAL_1, S.NOT_ACTIVE) and v.commanded is not None:
                v.commanded = None  # it fell back: boot it again
        if st == S.PRE_OPERATIONAL_2 and all(
                v.state in (S.READY_TO_OPERATE, S.OPERATIONAL) for v in mandatory):
            mn.nmt.handle(NmtEvent.MANDATORY_CNS_READY)
        elif st == S.READY_TO_OPERATE and all(v.state == S.OPERATIONAL for v in mandatory):
            mn.nmt.handle(NmtEvent.START_OPERATION)
