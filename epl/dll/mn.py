"""The POWERLINK Managing Node: the cycle, the boot-up of the CNs, loss handling (DS 301 §4.2,
§7.1.3, §7.4).

One cycle on a drift-free grid (CLOCK_MONOTONIC, sleep then spin):
SoC → for each CN in the isochronous list: PReq, wait for its PRes up to the PRes timeout →
SoA with one asynchronous service → the invited ASnd (or the MN's own) → idle until the next
grid point. A cycle whose start is already late by more than half a cycle is skipped, not sent
late, and counted (DLL_MNCycTimeExceed, 0x1C02).

Boot-up (§7.4): reduced cycle (SoA only) with IdentRequest to each configured CN, then the
isochronous cycle; what the MN asks of each CN while it boots is decided in :mod:`epl.boot`,
which this engine calls once per cycle and on each IdentResponse / StatusResponse.

A CN that misses its PRes until its threshold counter trips is dropped from the isochronous
list, reset (NMTResetNode) and identified again; the other CNs keep cycling. (DS 301 would send
the MN back to PRE_OPERATIONAL_1 for a lost *mandatory* CN; the cell's CNs are mandatory for the
boot only, so one failing device does not stop the others: documented policy.)
"""
from __future__ import annotations

import collections
import logging
from concurrent.futures import Future
import struct
from dataclasses import dataclass, field
from typing import Callable

from epl import frames as fr
from epl.boot import BootTimes, BootUp, CnBoot
from epl.clock import mono_ns, now_ns
from epl.constants import MessageType, NMTCommandId, NMTState, RequestedServiceId
from epl.dll.errors import ThresholdCounter
from epl.nmt import NmtEvent, Transition, mn_state_machine
from epl.dll.ring import SampleRing
from epl.dll.timer import CycleTimer
from epl.transport.base import Group, Transport, TxFrame

log = logging.getLogger("epl.dll.mn")
S = NMTState
_PREQ_HDR = struct.Struct("<BBBxBxBxH")


@dataclass
class CnSpec:
    """One CN as the MN is configured to expect it (0x1F81, 0x1F84..0x1F88, 0x1F92)."""

    node_id: int
    mandatory: bool = True
    #: the expected identity (0x1F84..0x1F88); 0: not checked
    vendor_id: int = 0
    product_code: int = 0
    device_type: int = 0
    revision_number: int = 0
    serial_number: int = 0
    preq_payload_size: int = 36
    pres_timeout_us: int = 400  # NMT_MNCNPResTimeout_AU32 (0x1F92), here in µs
    #: DLL_MNCNLossPResThreshold_AU32 (0x1C09); see CnConfig.loss_soc_threshold for why 96
    loss_pres_threshold: int = 96


@dataclass
class CnView:
    spec: CnSpec
    boot: CnBoot = CnBoot.UNIDENTIFIED
    state: NMTState = S.NMT_GS_OFF  # last NMTStatus the CN reported
    ident: fr.IdentResponse | None = None
    loss_pres: ThresholdCounter = field(default_factory=ThresholdCounter)
    rpdo: bytes = b""  # payload of its last PRes
    rpdo_t_ns: int = 0
    #: CLOCK_REALTIME ns when its last PReq was handed to the socket (latency's end point)
    preq_t_ns: int = 0
    #: exception signalling (DS 301 §6.5.3): EN as its last PRes showed it, and EA as the MN
    #: sends it; EN != EA: new error entries wait to be read by a StatusRequest
    en: bool = False
    ea: bool = False
    #: the error entries of its last StatusResponse (the newest last)
    error_entries: tuple = ()
    pres_received: int = 0
    pres_missed: int = 0
    lost_count: int = 0
    rs: int = 0  # pending asynchronous frames it signalled
    commanded: NMTCommandId | None = None  # last state command sent, to send it once
    config_future: Future | None = None


@dataclass
class MnCounters:
    cycles: int = 0
    cycles_skipped: int = 0  # DLL_MNCycTimeExceed_REC (0x1C02) CumulativeCnt
    frames_undecodable: int = 0
    frames_unexpected: int = 0  # from unknown nodes, or out of their slot
    asnd_received: int = 0
    soc_late_ns_max: int = 0


@dataclass(frozen=True)
class MnHooks:
    """What the layers above the MN's data link layer give it, once, at construction (epl.device
    builds them from the MN's OD and its application)."""

    #: configuration of a freshly identified CN (§7.4.2.2, e.g. SDO writes): a Future that
    #: resolves when done (None: nothing to do); a failed future = not booted
    configure: Callable[[int], Future | None] | None = None
    #: ASnd frames the MN does not handle itself (SDO): the SDO client
    on_asnd: Callable[[fr.Frame], None] | None = None
    #: after each CN's PReq/PRes slot, with its node ID, before the next PReq leaves: an
    #: application may act on a PRes within the cycle (MnDevice's process_after)
    after_slot: tuple[Callable[[int], None], ...] = ()
    #: after every cycle's asynchronous phase: exchange process data here (fast!)
    on_cycle: tuple[Callable[["ManagingNode"], None], ...] = ()
    #: a CN identified, operational or lost: (node ID, what)
    on_cn_event: tuple[Callable[[int, str], None], ...] = ()
    #: one of the MN's own ASnd frames has just left (its queue holds them until an SoA
    #: gives the MN the slot): the SDO client's timers run from here
    on_asnd_sent: Callable[[fr.Frame], None] | None = None


@dataclass
class MnConfig:
    cycle_us: int = 1000
    #: the most the cycle timer spins before a SoC (CycleTimer): SCHED_FIFO wake-ups here are
    #: 10-50 µs late, so 30 µs keeps the SoC jitter at the wake-up's tail for a few % of a core
    spin_us: int = 30
    #: busy-poll this long for each PRes before sleeping in select: a sleeping MN pays the
    #: core's wake-up latency (~50-150 µs here) on every PRes; spinning costs CPU instead
    pres_spin_us: int = 0
    #: cycles between StatusRequests to one CN while nothing else is asked
    status_request_interval: int = 200
    boot_listen_ms: int = 50  # NOT_ACTIVE: listen for another MN before starting
    #: NMT_BootTime_REC (0x1F89): the timeout of each boot step of a CN (epl.boot)
    boot_times: BootTimes = field(default_factory=BootTimes)


class ManagingNode:
    def __init__(self, transport: Transport, cns: list[CnSpec], config: MnConfig | None = None,
                 node_id: int = fr.MN, hooks: MnHooks = MnHooks()) -> None:
        self.t = transport
        self.hooks = hooks
        self.cfg = config or MnConfig()
        self.node_id = node_id
        self.cns: dict[int, CnView] = {
            s.node_id: CnView(s, loss_pres=ThresholdCounter(s.loss_pres_threshold)) for s in cns}
        self.nmt = mn_state_machine()
        self.nmt.listeners.append(self._on_transition)
        self.nmt.settle()
        self.counters = MnCounters()
        self.asnd_queue: collections.deque[fr.Frame] = collections.deque()
        # the cycle's frames, prebuilt in the transport's buffers and patched in place:
        # the SoC's times, each PReq's RD flag and payload, the SoA's service and target
        self._soc_tx = transport.tx_frame(Group.SOC, fr.SOC_SOA_LEN)
        fr.SoC(src=node_id).encode_into(self._soc_tx.pl)
        self._soa_tx = transport.tx_frame(Group.SOA, fr.SOC_SOA_LEN)
        fr.SoA(src=node_id).encode_into(self._soa_tx.pl)
        self._preq_tx: dict[int, TxFrame] = {}
        #: each CN's PReq payload, a view into its prebuilt PReq: the device packs into it
        self.preq_payload: dict[int, memoryview] = {}
        for n, v in self.cns.items():
            self._build_preq(n, v.spec.preq_payload_size)
        self._own_slot_last = False
        self._invite_rr: collections.deque[int] = collections.deque(sorted(self.cns))
        self._status_due = 0
        self._sdo_invites: dict[int, int] = {}
        #: CNs the asynchronous scheduler must look at: RS > 0 (a frame to invite) or EN != EA
        #: (error entries to read) was seen; it drops those that need nothing any more, so a
        #: quiet segment costs it nothing per CN
        self.attention: set[int] = set()
        self._start_mono = 0
        self._rd = False
        self.timer = CycleTimer(self.cfg.spin_us * 1000)
        #: MN-side PReq→PRes time per CN, ns (the last 4096)
        self.pres_latency_ns: dict[int, SampleRing] = {n: SampleRing() for n in self.cns}
        #: the boot-up of the CNs (epl.boot): called once per cycle and on their ASnd
        self.boot = BootUp(self, self.cfg.boot_times)

    @property
    def state(self) -> NMTState:
        return self.nmt.state

    # -- application side -------------------------------------------------------------------
    def set_preq_payload(self, node: int, payload: bytes) -> None:
        """The payload of `node`'s PReqs from now on (cut or padded to its PReq size)."""
        n = self.cns[node].spec.preq_payload_size
        if len(self.preq_payload[node]) != n:
            self._build_preq(node, n)
        view = self.preq_payload[node]
        m = min(n, len(payload))
        view[:m] = payload[:m]
        view[m:n] = bytes(n - m)

    def _build_preq(self, node: int, size: int) -> None:
        tx = self.t.tx_frame(node, 10 + size)
        _PREQ_HDR.pack_into(tx.pl, 0, 0x03, node, self.node_id, 0x01 if self._rd_now() else 0,
                            0, size)
        self._preq_tx[node] = tx
        self.preq_payload[node] = tx.pl[10:10 + size]

    def _rd_now(self) -> bool:
        return getattr(self, "_rd", False)

    def queue_asnd(self, frame: fr.Frame) -> None:
        """Queue an ASnd of the MN's own (NMT command, SDO); one leaves per cycle."""
        self.asnd_queue.append(frame)
        if isinstance(frame, fr.Sdo):
            self._sdo_invites[frame.dst] = 20  # invite it for its answers

    def send_nmt_command(self, node: int, command: NMTCommandId) -> None:
        self.queue_asnd(fr.NMTCommand(dst=node, src=self.node_id, command_id=command))

    # -- main loop --------------------------------------------------------------------------
    def run(self, should_stop: Callable[[], bool]) -> None:
        cyc = self.cfg.cycle_us * 1000
        # NOT_ACTIVE: listen for another MN for a moment (NMT_BootTime), then start
        end = mono_ns() + self.cfg.boot_listen_ms * 1_000_000
        while mono_ns() < end and not should_stop():
            rx = self.t.recv(0.01)
            if rx is not None and rx.frame[0] & 0x7F in (MessageType.SOC, MessageType.SOA):
                log.error("another MN (node %d) is active on the segment", rx.frame[2])
        self.nmt.handle(NmtEvent.BOOT_TIMEOUT)
        self._start_mono = mono_ns()
        start_wall = now_ns()
        deadline = self._start_mono + cyc
        sleep_until = self.timer.sleep_until
        while not should_stop():
            now = sleep_until(deadline)
            late = now - deadline
            if late > cyc // 2:
                skipped = late // cyc + 1
                self.counters.cycles_skipped += skipped
                deadline += skipped * cyc
                continue
            if late > self.counters.soc_late_ns_max:
                self.counters.soc_late_ns_max = late
            self._cycle(deadline, start_wall + (deadline - self._start_mono))
            deadline += cyc

    def _cycle(self, t_mono: int, t_wall: int) -> None:
        self.counters.cycles += 1
        st = self.nmt.state
        if st in _ISOCHRONOUS:
            s, ns = divmod(t_wall, 1_000_000_000)
            _SOC_TIMES.pack_into(self._soc_tx.pl, 6, s, ns, (t_mono - self._start_mono) // 1000)
            self.t.send_tx(self._soc_tx)
            rd = st == S.OPERATIONAL
            if rd != self._rd:
                self._rd = rd
                for tx in self._preq_tx.values():
                    tx.pl[4] = tx.pl[4] & ~fr.PREQ_RD | (fr.PREQ_RD if rd else 0)
            after = self.hooks.after_slot
            poll = self._poll_cn
            for node, view in self.cns.items():
                if view.boot in _POLLED:
                    poll(view, rd)
                for fn in after:
                    fn(node)
        self._async_phase(t_mono)
        self.boot.step()
        for fn in self.hooks.on_cycle:
            fn(self)

    def _poll_cn(self, view: CnView, rd: bool) -> None:
        """One slot: the CN's prebuilt PReq leaves, then its PRes is awaited up to the PRes
        timeout; other frames that come meanwhile are handled on the way."""
        node = view.spec.node_id
        t = self.t
        view.preq_t_ns = now_ns()
        t0 = mono_ns()
        t.send_tx(self._preq_tx[node])
        deadline = t0 + view.spec.pres_timeout_us * 1000
        spin_end = t0 + self.cfg.pres_spin_us * 1000
        next_frame, wait = t.next_frame, t.wait
        while True:
            f = next_frame()
            if f is None:
                now = mono_ns()
                left = deadline - now
                if left <= 0:
                    self._pres_missed(view)
                    return
                if now >= spin_end:  # else busy-poll: no wake-up latency for the answer
                    wait(left / 1e9)
                continue
            if f[0] & 0x7F == MessageType.PRES and f[2] == node:
                self._pres_received(view, f, t.rx_t_ns, mono_ns() - t0)
                return
            self._dispatch_other(f)

    def _pres_received(self, view: CnView, f: memoryview, t_ns: int, latency_ns: int) -> None:
        # PRes (DS 301 Table 41): 3 NMTStatus, 5 flags PR (bits 3-5) RS (bits 0-2),
        # 8 Size, 10 payload
        n = len(f)
        size = f[8] | f[9] << 8 if n >= 10 else -1
        if size < 0 or 10 + size > n:
            self.counters.frames_undecodable += 1
            self._pres_missed(view)
            return
        view.pres_received += 1
        loss = view.loss_pres
        if loss.count:
            loss.count -= 1
        state = _STATE_OF.get(f[3])
        if state is not view.state and state is not None:
            view.state = state
            self.boot.reported(view.spec.node_id)  # a fall back is looked at in its next step
        view.rs = rs = f[5] & 0x07
        view.en = en = f[4] & fr.PRES_EN != 0
        if rs or en != view.ea:  # a frame to invite, or new error entries to read
            self.attention.add(view.spec.node_id)
        view.rpdo, view.rpdo_t_ns = bytes(f[10:10 + size]), t_ns
        self.pres_latency_ns[view.spec.node_id].append(latency_ns)

    def _pres_missed(self, view: CnView) -> None:
        view.pres_missed += 1
        if view.loss_pres.error():
            self._drop(view, "loss of PRes (threshold counter 0x1C09 reached)")

    def _drop(self, view: CnView, reason: str) -> None:
        self.boot.lost(view, reason)  # reset it and boot it again (epl.boot)
        # a reset CN starts its exception signalling over (EN = EA = 0)
        view.en = view.ea = False
        tx = self._preq_tx.get(view.spec.node_id)
        if tx is not None:
            tx.pl[4] &= ~fr.PREQ_EA

    # -- asynchronous phase -------------------------------------------------------------------
    def _async_phase(self, t_mono: int) -> None:
        svc, target = self._schedule()
        _SOA_VAR.pack_into(self._soa_tx.pl, 3, int(self.nmt.state),
                           self._soa_flags(svc, target), int(svc), target)
        self.t.send_tx(self._soa_tx)
        if target == self.node_id:
            frame = self.asnd_queue.popleft()
            self.t.send(fr.encode(frame), Group.ASND)  # C_DLL_MULTICAST_ASND
            self.boot.sent(frame)
            if self.hooks.on_asnd_sent is not None and isinstance(frame, fr.Sdo):
                self.hooks.on_asnd_sent(frame)
            return
        if svc == RequestedServiceId.NO_SERVICE:
            self._drain(0.0)
            return
        # wait for the invited node's ASnd, until shortly before the next SoC
        end = t_mono + self.cfg.cycle_us * 1000 - (self.cfg.spin_us + 150) * 1000
        t = self.t
        while True:
            f = t.next_frame()
            if f is None:
                left = end - mono_ns()
                if left <= 0:
                    return
                t.wait(left / 1e9)
                continue
            if f[0] & 0x7F == MessageType.ASND and f[2] == target:
                self._on_asnd(f)
                return
            self._dispatch_other(f)

    def _schedule(self) -> tuple[RequestedServiceId, int]:
        """Which asynchronous service this cycle's SoA asks for (one per cycle)."""
        if self.attention:
            self._settle_attention()
        if self.asnd_queue:
            # its own frame, unless it sent one last cycle and a CN's answer is due
            answers_due = any(self.cns[n].boot != CnBoot.UNIDENTIFIED
                              for n in self._sdo_invites) or self._any_rs()
            if not (self._own_slot_last and answers_due):
                self._own_slot_last = True
                return RequestedServiceId.UNSPECIFIED_INVITE, self.node_id
        self._own_slot_last = False
        # CNs that signalled a pending frame (RS) or have an SDO answer due; an SDO answer's
        # invitations are counted down as they are given (counted on every SoA instead, they
        # ran out before the CN's turn came when many CNs waited: 20 and more)
        invites = self._sdo_invites
        if invites or self._any_rs():
            for _ in range(len(self._invite_rr)):
                node = self._invite_rr[0]
                self._invite_rr.rotate(-1)
                v = self.cns[node]
                if v.boot != CnBoot.UNIDENTIFIED and (v.rs > 0 or node in invites):
                    v.rs = 0
                    left = invites.get(node)
                    if left is not None:
                        if left <= 1:
                            del invites[node]
                        else:
                            invites[node] = left - 1
                    return RequestedServiceId.UNSPECIFIED_INVITE, node
        due = self.boot.status_request(self.counters.cycles)  # error signalling (epl.boot)
        if due is not None:
            return RequestedServiceId.STATUS_REQUEST, due[0]
        for node in sorted(self.attention):  # new error entries signalled (EN != EA): read them
            v = self.cns[node]
            if v.en != v.ea and v.boot != CnBoot.UNIDENTIFIED:
                return RequestedServiceId.STATUS_REQUEST, node
        if self.boot.unidentified:
            for _ in range(len(self._invite_rr)):
                node = self._invite_rr[0]
                self._invite_rr.rotate(-1)
                if self.cns[node].boot == CnBoot.UNIDENTIFIED:
                    return RequestedServiceId.IDENT_REQUEST, node
        self._status_due += 1
        if self._status_due >= self.cfg.status_request_interval // max(1, len(self.cns)):
            self._status_due = 0
            node = self._invite_rr[0]
            self._invite_rr.rotate(-1)
            return RequestedServiceId.STATUS_REQUEST, node
        return RequestedServiceId.NO_SERVICE, 0

    def _any_rs(self) -> bool:
        cns = self.cns
        for node in self.attention:
            if cns[node].rs:
                return True
        return False

    def _settle_attention(self) -> None:
        """Drop the CNs that signal nothing any more (RS = 0, EN = EA) from ``attention``."""
        cns = self.cns
        done = [n for n in self.attention if not cns[n].rs and cns[n].en == cns[n].ea]
        self.attention.difference_update(done)

    def _soa_flags(self, svc: int, target: int) -> int:
        """The SoA's EA/ER flags for the invited node (error signalling, DS 301 §6.5): ER in a
        StatusRequest while epl.boot initialises the CN's error signalling."""
        if svc == RequestedServiceId.STATUS_REQUEST and self.boot.er(target):
            return fr.SOA_ER
        return 0

    def _drain(self, timeout: float) -> None:
        t = self.t
        f = t.next_frame()
        if f is None and timeout > 0:
            t.wait(timeout)
            f = t.next_frame()
        while f is not None:
            self._dispatch_other(f)
            f = t.next_frame()

    def _dispatch_other(self, f: memoryview) -> None:
        mt = f[0] & 0x7F
        if mt == MessageType.ASND:
            self._on_asnd(f)
        else:
            self.counters.frames_unexpected += 1  # late PRes, a PRes of an unknown node, ...

    def _on_asnd(self, f: memoryview) -> None:
        try:
            frame = fr.decode(f)
        except fr.DecodeError as exc:
            self.counters.frames_undecodable += 1
            log.debug("undecodable ASnd dropped: %s", exc)
            return
        view = self.cns.get(frame.src)
        if view is None:
            self.counters.frames_unexpected += 1
            return
        self.counters.asnd_received += 1
        if isinstance(frame, fr.IdentResponse):
            self.boot.on_ident(view, frame)
        elif isinstance(frame, fr.StatusResponse):
            self.boot.on_status(view, frame)
            self._acknowledge(view, frame)
        elif isinstance(frame, fr.Sdo) and self.hooks.on_asnd is not None:
            self.hooks.on_asnd(frame)
        elif isinstance(frame, fr.NMTRequest):
            log.info("CN %d requests NMT command 0x%02X", frame.src, frame.requested_command_id)

    def _acknowledge(self, view: CnView, frame: fr.StatusResponse) -> None:
        """The error entries are read: EA follows EN in the CN's PReqs (DS 301 §6.5.3), so the
        CN may signal its next entries; new entries are logged once."""
        old = view.error_entries
        view.error_entries = frame.error_entries
        for e in frame.error_entries:
            if e not in old:
                log.warning("CN %d error entry: type 0x%04X code 0x%04X time %d info %s",
                            view.spec.node_id, e.entry_type, e.error_code, e.time_stamp,
                            e.additional_information)
        en = frame.en
        view.en = en
        if view.ea != en:
            view.ea = en
            tx = self._preq_tx.get(view.spec.node_id)
            if tx is not None:
                tx.pl[4] = tx.pl[4] & ~fr.PREQ_EA | (fr.PREQ_EA if en else 0)

    def _on_transition(self, tr: Transition) -> None:
        log.info("MN: %s -> %s (%s, %s)", tr.old.name, tr.new.name, tr.transition_id,
                 tr.event.name)


_STATES = frozenset(int(s) for s in NMTState)
#: NMT state code -> NMTState (a dict lookup: far cheaper than calling the Enum)
_STATE_OF = {int(s): s for s in NMTState}
_ISOCHRONOUS = frozenset({S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE, S.OPERATIONAL})
_POLLED = frozenset({CnBoot.IDENTIFIED, CnBoot.OPERATIONAL})
#: SoC octets 6-21: NetTime seconds, nanoseconds, RelativeTime (µs)
_SOC_TIMES = struct.Struct("<IIQ")
#: SoA octets 3-7: NMTStatus, flags (EA, ER), reserved, RequestedServiceID, its target
_SOA_VAR = struct.Struct("<BBxBB")
