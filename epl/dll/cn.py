"""A POWERLINK Controlled Node: its data link layer cycle and NMT (DS 301 §4.2, §7.1.4).

The hot path is the answer to a PReq: the PRes is kept pre-built in the transport's frame
buffer (Ethernet header, NMT status, RD flag and the TPDO payload), so on a PReq the node only
checks two header octets and sends it; the RPDO is copied into the OD and the next TPDO packed
straight into that buffer after the answer has left. Frames are read without records or
failed system calls (Transport.next_frame), and per cycle the node does only what DS 301's
cycle asks of it: the asynchronous services and counters are ticked once per SoC, not per
frame. docs/DESIGN.md, "Timing", gives the cost of each part.

PDO payloads are bytes here: the layers above (epl.device: the OD's PDO plans) give the node
its hooks once (:class:`CnHooks`): the TPDO for each next PRes, the RPDO of each PReq, the SDO
server, the NMT listeners.
"""
from __future__ import annotations

import collections
import logging
import struct
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

from epl import frames as fr
from epl.clock import mono_ns
from epl.cn_status import CnStatus
from epl.constants import MessageType, NMTState, RequestedServiceId
from epl.dll.errors import ThresholdCounter
from epl.nmt import COMMAND_EVENTS, NmtEvent, Transition, cn_state_machine
from epl.constants import C_DLL_ISOCHR_MAX_PAYL
from epl.transport.base import MAX_FRAME, Group, Transport

log = logging.getLogger("epl.dll.cn")

S = NMTState
_ISOCHRONOUS = frozenset({S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE, S.OPERATIONAL, S.STOPPED})
_ANSWERS_PREQ = frozenset({S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE, S.OPERATIONAL})
#: states a SoC moves on (NMT_CT2, NMT_CT4, NMT_CT12)
_BEFORE_ISOCHRONOUS = frozenset({S.NOT_ACTIVE, S.BASIC_ETHERNET, S.PRE_OPERATIONAL_1})
#: the SoC's length up to RelativeTime (DS 301 Table 38)
_SOC_LEN = 22
_PRES_HDR = struct.Struct("<BBBBBBBxH")
#: while a SoC gap lasts, one loss of SoC is counted every this many cycles
GAP_RECOUNT = 8


class AsndService(Protocol):
    """An asynchronous service on the node (the SDO server): gets frames, sends via a queue."""

    def handle(self, frame: fr.Sdo) -> None: ...

    def tick(self, now_ns: int) -> None: ...


@dataclass(frozen=True)
class CnHooks:
    """What the layers above the CN's data link layer give it, once, at construction
    (epl.device builds them from the OD; a bare test node may pass none)."""

    #: the PReq payload and its RD flag, for each PReq received in OPERATIONAL (after the PRes)
    on_rpdo: Callable[[memoryview, bool], None] | None = None
    #: pack the TPDO for the next PRes into the view given (the PRes buffer's payload) and
    #: return its length; asked after each PReq has been answered
    pack_tpdo: Callable[[memoryview], int] | None = None
    #: the asynchronous service (the SDO server): ASnd SDO frames to this node, a tick per poll
    asnd: AsndService | None = None
    #: every NMT state change, after the node's own handling
    on_transition: tuple[Callable[[Transition], None], ...] = ()
    #: descriptors that end a wait early (an application's "data to work on"): see Pollable
    wake_fds: tuple[int, ...] = ()
    #: VerifyConfigurationDate/Time (0x1020/1,2) for each IdentResponse
    verify_configuration: Callable[[], tuple[int, int]] | None = None


@dataclass(frozen=True)
class Identity:
    """What the node says of itself in its IdentResponse (0x1000, 0x1018)."""

    device_type: int = 0
    vendor_id: int = 0
    product_code: int = 0
    revision_number: int = 0
    serial_number: int = 0
    host_name: str = ""


@dataclass
class CnConfig:
    node_id: int
    cycle_us: int = 1000  # NMT_CycleLen_U32 (0x1006)
    #: how late a SoC may be before it counts as lost (DLL_LossOfFrameTolerance_U32, 0x1C14).
    #: The MN sends a late SoC up to half a cycle late (later, it skips the cycle), so the
    #: cell's CNs tolerate one cycle: only a SoC that is really missing counts.
    soc_tolerance_us: int = 1000
    #: DLL_CNLossSoC_REC.Threshold_U32 (0x1C0B/3). DS 301's default 15 drops the CN after two
    #: losses; the cell defaults to 12 (96), so host stalls of several ms are survived and a
    #: dead MN is still noticed within ~100 cycles (see _check_soc_timeout). 15 = standard.
    loss_soc_threshold: int = 96
    pres_payload_size: int = 36  # PResActPayloadLimit_U16 (0x1F98/5)
    preq_payload_size: int = 36
    identity: Identity = field(default_factory=Identity)
    feature_flags: int = 0x0000_0045  # isochronous, SDO by ASnd, dynamic PDO mapping


@dataclass
class CnCounters:
    """Observable counters of the CN's data link layer."""

    preq_received: int = 0
    pres_sent: int = 0
    soc_received: int = 0
    asnd_sent: int = 0
    frames_undecodable: int = 0
    frames_ignored: int = 0
    preq_stale: int = 0  # PReqs older than a cycle when read: not answered
    soa_stale: int = 0  # SoAs inviting this node, older than a cycle when read: not answered
    loss_of_soc: ThresholdCounter = field(default_factory=ThresholdCounter)
    resets: int = 0


class ControlledNode:
    """One CN on one transport; call :meth:`poll` in a loop (or :meth:`run`)."""

    def __init__(self, transport: Transport, config: CnConfig,
                 hooks: CnHooks = CnHooks()) -> None:
        self.t = transport
        self.cfg = config
        self.hooks = hooks
        transport.wake_fds = hooks.wake_fds
        #: the NMT state answers PReqs / a SoC moves it on (kept with every transition)
        self._answers_preq = False
        self._before_iso = False
        self.nmt = cn_state_machine()
        self.nmt.listeners.append(self._on_transition)
        self.counters = CnCounters(loss_of_soc=ThresholdCounter(config.loss_soc_threshold))
        self.asnd_queue: collections.deque[fr.Frame] = collections.deque()
        #: the IdentResponse and StatusResponse it sends when a SoA invites it (epl.cn_status)
        self.status = CnStatus(config, hooks.verify_configuration)
        #: the PRes, prebuilt: header octets 0-9 (DS 301 Table 41), the TPDO from octet 10
        self._pres_tx = transport.tx_frame(Group.PRES, MAX_FRAME)
        self._pres = self._pres_tx.pl
        self._tpdo_view = self._pres[10:10 + C_DLL_ISOCHR_MAX_PAYL]
        self._tpdo_len = config.pres_payload_size
        self._next_soc_ns: int | None = None
        self._gap_cycles = 0
        self._stale_ns = config.cycle_us * 1000
        #: this cycle's PRes has left (reset by the SoC): the application may work now
        self.answered = False
        self._soc_mono = 0
        self.last_soc_rx_ns = 0
        self.nmt.reset_hooks[S.NMT_GS_RESET_COMMUNICATION] = self._reset_communication
        self.nmt.settle()
        self._rebuild_pres()

    # -- application side -------------------------------------------------------------------
    @property
    def state(self) -> NMTState:
        return self.nmt.state

    def set_tpdo(self, payload: bytes | bytearray | memoryview) -> None:
        """The TPDO sent in the next PRes (padded or cut to the configured size)."""
        n = self.cfg.pres_payload_size
        m = min(n, len(payload))
        view = self._tpdo_view
        view[:m] = payload[:m]
        if m < n:
            view[m:n] = bytes(n - m)
        self._tpdo_len = n
        self._rebuild_pres()

    def repack_tpdo(self) -> None:
        """Pack the TPDO hook's payload into the next PRes now (after the application changed
        the objects it maps, so a new value leaves with the very next PRes)."""
        pack = self.hooks.pack_tpdo
        if pack is not None:
            self._tpdo_len = pack(self._tpdo_view)
            self._rebuild_pres()

    def set_cycle(self, cycle_us: int) -> None:
        """NMT_CycleLen_U32 (0x1006) changed: the SoC watchdog and the PReq age limit follow."""
        self.cfg.cycle_us = cycle_us
        self.cfg.soc_tolerance_us = max(self.cfg.soc_tolerance_us, cycle_us)
        self._stale_ns = cycle_us * 1000

    @property
    def _soc_window_ns(self) -> int:
        """How long after a SoC the next one may come before it counts as lost."""
        return (self.cfg.cycle_us + self.cfg.soc_tolerance_us) * 1000

    def app_may_run(self) -> bool:
        """True outside the window between the SoC and this node's PRes: application work
        done then would delay the answer to the PReq, the one thing that must be fast."""
        if self.answered or not self._answers_preq:
            return True
        # not polled this cycle (or the PReq is late): after half a cycle, work anyway
        return mono_ns() - self._soc_mono > self.cfg.cycle_us * 500

    def add_error(self, entry: fr.ErrorEntry) -> None:
        """An error entry for the MN: listed in the StatusResponse, signalled by EN (§6.5)."""
        if self.status.add_error(entry):
            self._rebuild_pres()

    def queue_asnd(self, frame: fr.Frame) -> None:
        """Queue an ASnd; it leaves when the MN invites this node (UnspecifiedInvite)."""
        self.asnd_queue.append(frame)
        self._rebuild_pres()  # RS changes

    # -- the cycle --------------------------------------------------------------------------
    def run(self, should_stop: Callable[[], bool], poll_s: float = 0.05) -> None:
        while not should_stop():
            self.poll(poll_s)

    def poll(self, timeout: float) -> None:
        """Handle every frame queued; if there is none, wait for one (at most `timeout` s, or
        until the SoC is due) and handle what came."""
        t = self.t
        f = t.next_frame()
        if f is None:
            now = mono_ns()
            nxt = self._next_soc_ns
            if nxt is not None:
                left = (nxt - now) / 1e9
                timeout = left if left < timeout else timeout
            if timeout < 0.0:
                timeout = 0.0
            hold = 0.0
            if t.wake_fds and not self.answered and self._answers_preq:
                # between the SoC and our PRes the application may not run: its descriptors
                # would only wake the loop for nothing; frames, and the end of the hold, do
                hold = (self._soc_mono + self.cfg.cycle_us * 500 - now) / 1e9
            if hold > 0.0:
                t.wait(hold if hold < timeout else timeout, wake=False)
            else:
                t.wait(timeout)
            f = t.next_frame()
        dispatch = self._dispatch
        while f is not None:
            dispatch(f, t.rx_t_ns)
            f = t.next_frame()
        nxt = self._next_soc_ns
        if nxt is not None and mono_ns() >= nxt:
            self._check_soc_timeout()

    def _dispatch(self, f: memoryview, t_ns: int) -> None:
        mt = f[0] & 0x7F
        me = self.cfg.node_id
        if mt == MessageType.PREQ:
            if f[1] != me:
                return
            self.counters.preq_received += 1
            if time.time_ns() - t_ns > self._stale_ns:
                # a PReq that waited in the socket (this process was stopped or starved):
                # answering it would put a late PRes into another node's slot
                self.counters.preq_stale += 1
                return
            if self._answers_preq:
                self.t.send_tx(self._pres_tx)  # the hot path: the prebuilt PRes leaves
                self.counters.pres_sent += 1
                self.answered = True
            self._on_preq(f)
        elif mt == MessageType.SOC:
            self._on_soc(f, t_ns)
        elif mt == MessageType.SOA:
            self._on_soa(f, t_ns)
        elif mt == MessageType.ASND:
            if f[1] == me or f[1] == fr.BROADCAST:
                self._on_asnd(f)
        elif mt == MessageType.PRES:
            return  # cross traffic: another node's PRes
        else:
            self.counters.frames_ignored += 1

    def _on_preq(self, f: memoryview) -> None:
        # PReq (DS 301 Table 39): flags octet 4 (RD = bit 0), Size octets 8-9, payload at 10
        n = len(f)
        size = f[8] | f[9] << 8 if n >= 10 else -1
        if size < 0 or 10 + size > n:
            self.counters.frames_undecodable += 1
            return
        self.status.ea = bool(f[4] & fr.PREQ_EA)
        hooks = self.hooks
        if hooks.on_rpdo is not None and self.nmt.state == S.OPERATIONAL:
            hooks.on_rpdo(f[10:10 + size], bool(f[4] & 0x01))
        pack = hooks.pack_tpdo
        if pack is not None:
            m = pack(self._tpdo_view)
            if m != self._tpdo_len:
                self._tpdo_len = m
                self._rebuild_pres()

    def _on_soc(self, f: memoryview, t_ns: int) -> None:
        if len(f) < _SOC_LEN:
            self.counters.frames_undecodable += 1
            return
        c = self.counters
        c.soc_received += 1
        self.last_soc_rx_ns = t_ns
        self.answered = False
        now = mono_ns()
        self._soc_mono = now
        if self._before_iso:
            self.nmt.handle(NmtEvent.SOC_RECEIVED)
        loss = c.loss_of_soc
        if loss.count:
            loss.count -= 1
        self._gap_cycles = 0
        self._next_soc_ns = now + self._soc_window_ns
        asnd = self.hooks.asnd
        if asnd is not None:  # retransmissions and timeouts of the SDO layers: once a cycle
            asnd.tick(now)

    def _check_soc_timeout(self) -> None:
        """Loss of SoC (DS 301 §4.7.6.2.1): the SoC did not come within cycle + tolerance.

        The first cycle of a gap counts one error; while the gap lasts, one more error is
        counted every ``GAP_RECOUNT`` cycles. A host stall of a few ms (the MN skipping cycles)
        then costs one error, not one per cycle, while a dead MN still trips the threshold
        (96 = 12 errors: about 12 × 8 = 96 cycles).
        """
        if self._next_soc_ns is None or mono_ns() < self._next_soc_ns:
            return
        if self.nmt.state not in _ISOCHRONOUS:
            self._next_soc_ns = None
            return
        first = self._gap_cycles == 0
        self._gap_cycles += 1
        self._next_soc_ns += self.cfg.cycle_us * 1000
        if not first and self._gap_cycles % GAP_RECOUNT:
            return
        if self.counters.loss_of_soc.error():
            log.warning("CN %d: loss of SoC threshold reached -> PRE_OPERATIONAL_1",
                        self.cfg.node_id)
            self._next_soc_ns = None
            self.nmt.handle(NmtEvent.DLL_ERROR)

    def _on_soa(self, f: memoryview, t_ns: int) -> None:
        try:
            soa = fr.SoA._decode(f)
        except fr.DecodeError:
            self.counters.frames_undecodable += 1
            return
        if self.nmt.state in (S.NOT_ACTIVE, S.BASIC_ETHERNET):
            self.nmt.handle(NmtEvent.SOC_OR_SOA_RECEIVED)
        if soa.requested_service_target != self.cfg.node_id:
            return
        if time.time_ns() - t_ns > self._stale_ns:
            # an invitation that waited in the socket (the node was starting, stopped or
            # starved): its asynchronous phase is over, and answering every such SoA at once
            # put a burst of ASnds into later cycles' phases (a starting camera sent 14
            # IdentResponses in a row, and the MN's SDO handshake with it went wrong)
            self.counters.soa_stale += 1
            return
        svc = soa.requested_service_id
        if svc == RequestedServiceId.IDENT_REQUEST:
            pr_rs = self._flags_pr_rs()
            self._send_asnd(self.status.ident_response(self.nmt.state, pr_rs >> 3, pr_rs & 7))
        elif svc == RequestedServiceId.STATUS_REQUEST:
            en = self.status.en
            self.status.on_status_request(soa.er)
            if self.status.en != en:  # ER = 1 cleared the entries: the PRes shows EN = 0 too
                self._rebuild_pres()
            pr_rs = self._flags_pr_rs()
            self._send_asnd(self.status.status_response(self.nmt.state, pr_rs >> 3, pr_rs & 7))
        elif svc == RequestedServiceId.UNSPECIFIED_INVITE and self.asnd_queue:
            self._send_asnd(self.asnd_queue.popleft())
            self._rebuild_pres()

    def _send_asnd(self, frame: fr.Frame) -> None:
        # ASnd goes to the ASnd multicast MAC (C_DLL_MULTICAST_ASND), as openPOWERLINK sends
        # it; the POWERLINK destination is in the frame
        self.t.send(fr.encode(frame), Group.ASND)
        self.counters.asnd_sent += 1

    def _on_asnd(self, f: memoryview) -> None:
        try:
            frame = fr.decode(f)
        except fr.DecodeError:
            self.counters.frames_undecodable += 1
            return
        if isinstance(frame, fr.NMTCommand):
            cid = int(frame.command_id)
            if 0x40 <= cid <= 0x4F and self.cfg.node_id not in frame.node_list:
                return
            ev = COMMAND_EVENTS.get(cid)
            if ev is not None:
                tr = self.nmt.handle(ev)
                if tr is not None and tr.new.name.startswith("NMT_GS"):
                    self.counters.resets += 1
                    self.nmt.settle()
        elif (isinstance(frame, fr.Sdo) and self.hooks.asnd is not None
              and frame.dst == self.cfg.node_id):
            self.hooks.asnd.handle(frame)

    # -- frames this node builds ---------------------------------------------------------------
    def _flags_pr_rs(self) -> int:
        rs = min(len(self.asnd_queue), 7)
        return (3 << 3 | rs) if rs else 0  # PR 3 = PRIO_GENERIC_REQUEST

    def _rebuild_pres(self) -> None:
        """The PRes header from the node's state (octets 0-9; the payload is in place)."""
        st = self.nmt.state
        rd = (0x01 if st == S.OPERATIONAL else 0) | (fr.PRES_EN if self.status.en else 0)
        n = self._tpdo_len
        _PRES_HDR.pack_into(self._pres, 0, 0x04, fr.BROADCAST, self.cfg.node_id, int(st), rd,
                            self._flags_pr_rs(), 0, n)
        self._pres_tx.set_length(10 + n)

    # -- NMT ------------------------------------------------------------------------------
    def _reset_communication(self) -> None:
        self.status.reset()
        self.counters.loss_of_soc.count = 0
        self._next_soc_ns = None
        self.asnd_queue.clear()

    def _on_transition(self, tr: Transition) -> None:
        log.info("CN %d: %s -> %s (%s, %s)", self.cfg.node_id, tr.old.name, tr.new.name,
                 tr.transition_id, tr.event.name)
        self._answers_preq = tr.new in _ANSWERS_PREQ
        self._before_iso = tr.new in _BEFORE_ISOCHRONOUS
        if hasattr(self, "_pres"):
            self._rebuild_pres()
        for fn in self.hooks.on_transition:
            fn(tr)
