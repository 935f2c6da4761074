"""The MN's boot-up of its CNs (DS 301 §7.4.2), apart from the MN's cycle engine.

The cycle engine (:mod:`epl.dll.mn`) moves frames; this module decides what the MN asks of each
CN while it boots. The engine calls it at fixed points only: :meth:`BootUp.step` once per cycle
after the asynchronous phase (it visits the CNs whose step waits on something, and those whose
reported NMT state changed, :meth:`BootUp.reported`: a segment of OPERATIONAL CNs costs it
nothing per CN), :meth:`BootUp.on_ident` / :meth:`BootUp.on_status` for each
IdentResponse / StatusResponse from a CN, :meth:`BootUp.lost` when the DLL drops a CN, and
:meth:`BootUp.status_request` / :meth:`BootUp.er` when it schedules a StatusRequest (the error
signalling of DS 301 §6.5 starts when a CN is identified: :class:`ErrSig`).

Each CN goes through the steps of :class:`Step`; every step that waits for the CN has its
NMT_BootTime_REC (0x1F89) timeout and one way out when it expires: NMTResetNode and start over
(the step's NMT command is also sent again while the CN has not moved, a lost command costs a
resend interval, not the boot). Nothing of an earlier attempt is taken for the current one:

* the configuration is a future of this attempt; a reset drops it (the device closes its SDO
  connection to the CN), a late confirmation of an old one is never looked at;
* after NMTResetNode the MN waits for an IdentResponse from a reset CN (NOT_ACTIVE,
  PRE_OPERATIONAL_1, or PRE_OPERATIONAL_2 once the MN sends SoCs) sent after the reset: one in a
  later state means the reset was lost, and it is sent again;
* a step advances only on the state its own command leads to (READY_TO_OPERATE after this
  attempt's NMTEnableReadyToOperate ...); a CN that reports an earlier state than it had reached
  after READY_TO_OPERATE fell back (lost the SoC): configured still, it is led through the
  NMT steps again, each with its timeout.

The expected identity (0x1F84..0x1F88, per CN) is checked field by field; 0 means "do not
check", as openPOWERLINK's MN reads it. A mismatch is logged once, with what was expected and
what came, and the CN stays unidentified (asked again; a corrected device or configuration
boots).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from enum import Enum, IntEnum, auto
from typing import TYPE_CHECKING

from epl import frames as fr
from epl.clock import mono_ns
from epl.constants import NMTCommandId, NMTState
from epl.nmt import NmtEvent
from epl.sdo.errors import SdoAbortError

if TYPE_CHECKING:
    from epl.dll.mn import CnView, ManagingNode

log = logging.getLogger("epl.dll.mn")
S = NMTState
_STATES = frozenset(int(s) for s in NMTState)
_ISOCHRONOUS_MN = frozenset({S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE, S.OPERATIONAL})
#: the MN's states in which it waits for its mandatory CNs to reach a boot step
_BOOTING_MN = frozenset({S.PRE_OPERATIONAL_1, S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE})


class CnBoot(IntEnum):  # IntEnum: hashed in C, looked up every cycle
    """Where the MN is in booting one CN, as the cycle engine needs it: who is asked to
    identify itself (UNIDENTIFIED), who is polled in the isochronous phase (IDENTIFIED,
    OPERATIONAL). The finer step is :class:`Step`."""

    UNIDENTIFIED = auto()
    CONFIGURING = auto()  # identity checked; the configuration (SDO) is under way
    IDENTIFIED = auto()  # identified and configured: in the isochronous list
    OPERATIONAL = auto()
    LOST = auto()


class Step(IntEnum):
    """One CN's boot step (§7.4.2.2: BOOT_STEP1 identification and configuration, BOOT_STEP2
    NMTEnableReadyToOperate, then NMTStartNode), each with the 0x1F89 entry that bounds it."""

    IDENTIFY = auto()  # IdentRequests until an IdentResponse passes the checks
    RESET = auto()  # NMTResetNode sent: wait for it to identify again (MNIdentificationTimeout)
    CONFIGURE = auto()  # the device's SDO configuration (MNConfigurationTimeout)
    WAIT_PREOP2 = auto()  # polled; the CN must reach PRE_OPERATIONAL_2 (MNTimeoutPreOp2)
    ENABLE_RTO = auto()  # NMTEnableReadyToOperate sent: READY_TO_OPERATE (MNTimeoutReadyToOp)
    WAIT_START = auto()  # READY_TO_OPERATE: until the MN leaves PRE_OPERATIONAL_2
    START = auto()  # NMTStartNode sent: OPERATIONAL (MNStartCNTimeout)
    OPERATIONAL = auto()


_COARSE = {Step.IDENTIFY: CnBoot.UNIDENTIFIED, Step.RESET: CnBoot.UNIDENTIFIED,
           Step.CONFIGURE: CnBoot.CONFIGURING, Step.WAIT_PREOP2: CnBoot.IDENTIFIED,
           Step.ENABLE_RTO: CnBoot.IDENTIFIED, Step.WAIT_START: CnBoot.IDENTIFIED,
           Step.START: CnBoot.IDENTIFIED, Step.OPERATIONAL: CnBoot.OPERATIONAL}
#: the order of the CN states a boot goes through (a report below the reached one: fell back)
_RANK = {S.NOT_ACTIVE: 0, S.PRE_OPERATIONAL_1: 1, S.PRE_OPERATIONAL_2: 2,
         S.READY_TO_OPERATE: 3, S.OPERATIONAL: 4}
#: the steps that wait on something each cycle (a timeout, a future, the MN's state); in
#: IDENTIFY the CN is only asked (the scheduler), in OPERATIONAL only watched (BootUp.reported)
_WAITING = frozenset({Step.RESET, Step.CONFIGURE, Step.WAIT_PREOP2, Step.ENABLE_RTO,
                      Step.WAIT_START, Step.START})


@dataclass(frozen=True)
class BootTimes:
    """NMT_BootTime_REC (0x1F89), µs. 0 = no timeout for that step."""

    wait_not_active_us: int = 50_000  # /1 MNWaitNotAct_U32 (the cell listens 50 ms)
    timeout_preop1_us: int = 500_000  # /2 MNTimeoutPreOp1_U32
    wait_preop1_us: int = 500_000  # /3 MNWaitPreOp1_U32
    timeout_preop2_us: int = 5_000_000  # /4 MNTimeoutPreOp2_U32
    timeout_ready_to_op_us: int = 2_000_000  # /5 MNTimeoutReadyToOp_U32
    identification_timeout_us: int = 2_000_000  # /6 MNIdentificationTimeout_U32
    software_timeout_us: int = 0  # /7 MNSoftwareTimeout_U32 (no software update here)
    configuration_timeout_us: int = 10_000_000  # /8 MNConfigurationTimeout_U32
    start_cn_timeout_us: int = 2_000_000  # /9 MNStartCNTimeout_U32

    @classmethod
    def from_od(cls, od) -> BootTimes:
        """From the MN's 0x1F89 (missing sub-entries keep their default)."""
        vals = {}
        for sub, name in enumerate(BOOT_TIME_FIELDS, 1):
            try:
                vals[name] = int(od.get(0x1F89, sub))
            except (KeyError, SdoAbortError):  # an OD without that sub-entry
                continue
        return cls(**vals)


#: BootTimes field of each 0x1F89 sub-index, from 1
BOOT_TIME_FIELDS = ("wait_not_active_us", "timeout_preop1_us", "wait_preop1_us",
                    "timeout_preop2_us", "timeout_ready_to_op_us",
                    "identification_timeout_us", "software_timeout_us",
                    "configuration_timeout_us", "start_cn_timeout_us")


class ErrSig(Enum):
    """The MN's side of a CN's error-signalling initialisation (DS 301 §6.5): StatusRequests
    with ER = 1 until EC = 1 came on a second request, then ER = 0 until EC = 0 (as
    openPOWERLINK's MN runs it); EC = 1 once initialised means the CN was reset."""

    WAIT_EC1 = auto()
    WAIT_EC0 = auto()
    READY = auto()


#: StatusRequests with ER = 0 answered EC = 1 before the initialisation starts over (a CN
#: reset meanwhile waits for ER = 1); openPOWERLINK's ERRSIG_WAIT_EC0_TIMEOUT_CNT
ERRSIG_WAIT_EC0_REQUESTS = 10


@dataclass
class CnBootState:
    """The boot-up of one CN: its step, since when, and the attempt it belongs to."""

    step: Step = Step.IDENTIFY
    attempt: int = 1
    since_ns: int = 0  # the step began (its timeout runs from here)
    sent_ns: int = 0  # the step's NMT command (or reset) last left
    reached: int = -1  # highest _RANK reported in this attempt
    mismatch: tuple | None = None  # the last identity mismatch logged
    resets: int = 0
    timeouts: dict[str, int] = field(default_factory=dict)  # step name -> expiries
    errsig: ErrSig = ErrSig.READY
    er: bool = False  # the ER flag of this CN's next StatusRequest
    errsig_requests: int = 0
    #: the next StatusRequest for the error signalling (BootUp.status_wanted) not before this
    #: cycle count
    status_not_before: int = 0


class BootUp:
    """The boot-up of every CN of one MN."""

    def __init__(self, mn: ManagingNode, times: BootTimes | None = None) -> None:
        self.mn = mn
        self.times = times or BootTimes()
        self.cn: dict[int, CnBootState] = {n: CnBootState() for n in mn.cns}
        #: the CNs not identified (yet, or again): the MN's IdentRequests go to these only
        self.unidentified: set[int] = set(mn.cns)
        #: the CNs whose step waits on something each cycle (a timeout, the configuration, the
        #: MN's state): :meth:`step` visits these only, so a segment of OPERATIONAL CNs costs
        #: the boot-up nothing per cycle whatever its size
        self.stepping: set[int] = set()
        #: CNs whose reported NMT state changed since the last step (:meth:`reported`): an
        #: OPERATIONAL CN is looked at again only then, for a fall back
        self.changed: set[int] = set()
        #: CNs whose error signalling wants a StatusRequest, in the order they came to want one
        self.status_wanted: dict[int, None] = {}
        t = self.times
        #: each waiting step's 0x1F89 timeout, ns (0: none)
        self._timeout = {Step.RESET: t.identification_timeout_us * 1000,
                         Step.CONFIGURE: t.configuration_timeout_us * 1000,
                         Step.WAIT_PREOP2: t.timeout_preop2_us * 1000,
                         Step.ENABLE_RTO: t.timeout_ready_to_op_us * 1000,
                         Step.START: t.start_cn_timeout_us * 1000}
        cyc = mn.cfg.cycle_us * 1000
        #: an NMT command is sent again when the CN has not moved after this long
        self.resend_ns = max(20 * cyc, 100_000_000)
        #: answers sent before a reset may still be on their way this long after it
        self.reset_guard_ns = max(3 * cyc, 20_000_000)

    # -- helpers ------------------------------------------------------------------------------
    def _enter(self, view: CnView, step: Step, now: int | None = None) -> None:
        node = view.spec.node_id
        rec = self.cn[node]
        rec.step = step
        rec.since_ns = rec.sent_ns = mono_ns() if now is None else now
        view.boot = coarse = _COARSE[step]
        if coarse == CnBoot.UNIDENTIFIED:
            self.unidentified.add(node)
        else:
            self.unidentified.discard(node)
            self.mn.attention.add(node)  # its RS or EN, ignored while unidentified, count now
        if step in _WAITING:
            self.stepping.add(node)
        else:
            self.stepping.discard(node)

    def reported(self, node: int) -> None:
        """The NMT state ``node`` reports changed (its PRes, a StatusResponse): its boot step is
        looked at in the next :meth:`step`, also when it is OPERATIONAL (a fall back)."""
        self.changed.add(node)

    def assume_operational(self, view: CnView) -> None:
        """Take a CN as booted, its error signalling initialised: benchmarks and tests that
        start from a running segment without booting it."""
        rec = self.cn[view.spec.node_id]
        self._enter(view, Step.OPERATIONAL)
        rec.reached, rec.errsig, rec.er = _RANK[S.OPERATIONAL], ErrSig.READY, False
        self._want_status(view.spec.node_id, False)
        view.state = S.OPERATIONAL

    def _want_status(self, node: int, due: bool) -> None:
        if due:
            self.status_wanted[node] = None
        else:
            self.status_wanted.pop(node, None)

    def _command(self, view: CnView, command: NMTCommandId, now: int) -> None:
        self.mn.send_nmt_command(view.spec.node_id, command)
        view.commanded = command
        self.cn[view.spec.node_id].sent_ns = now

    def _event(self, node: int, what: str) -> None:
        for fn in self.mn.hooks.on_cn_event:
            fn(node, what)

    def reset(self, view: CnView, reason: str, *, event: str = "reset") -> None:
        """NMTResetNode, and boot the CN again from the start (a new attempt)."""
        node = view.spec.node_id
        rec = self.cn[node]
        if event == "reset":
            log.warning("CN %d: %s (boot step %s, attempt %d); NMTResetNode, booting it again",
                        node, reason, rec.step.name, rec.attempt)
        rec.attempt += 1
        rec.resets += 1
        rec.reached = -1
        view.config_future = None
        view.ident = None
        view.state = S.NMT_GS_OFF
        now = mono_ns()
        self._enter(view, Step.RESET, now)
        self._command(view, NMTCommandId.NMT_RESET_NODE, now)
        view.commanded = None
        self._event(node, f"{event}: {reason}")

    def lost(self, view: CnView, reason: str) -> None:
        """The DLL dropped the CN (loss of PRes): reset it and boot it again."""
        log.warning("CN %d lost: %s; resetting it and booting it again", view.spec.node_id,
                    reason)
        view.lost_count += 1
        self.reset(view, reason, event="lost")

    def _timed_out(self, view: CnView, rec: CnBootState, what: str) -> None:
        rec.timeouts[rec.step.name] = rec.timeouts.get(rec.step.name, 0) + 1
        self.reset(view, what)

    def sent(self, frame: fr.Frame) -> None:
        """An ASnd of the MN's own has left: a reset's guard time runs from here (it may have
        waited in the MN's queue for several cycles)."""
        if isinstance(frame, fr.NMTCommand) and frame.command_id == NMTCommandId.NMT_RESET_NODE:
            rec = self.cn.get(frame.dst)
            if rec is not None and rec.step == Step.RESET:
                rec.sent_ns = mono_ns()

    # -- frames from a CN ---------------------------------------------------------------------
    def on_ident(self, view: CnView, ident: fr.IdentResponse) -> None:
        state = NMTState(ident.nmt_status) if ident.nmt_status in _STATES else None
        if state is not None and state != view.state:
            view.state = state
            self.changed.add(view.spec.node_id)
        rec = self.cn[view.spec.node_id]
        if rec.step not in (Step.IDENTIFY, Step.RESET):
            return
        now = mono_ns()
        fresh = state in (S.NOT_ACTIVE, S.PRE_OPERATIONAL_1) or (
            state == S.PRE_OPERATIONAL_2 and self.mn.nmt.state in _ISOCHRONOUS_MN)
        if rec.step == Step.RESET:
            if now - rec.sent_ns < self.reset_guard_ns:
                return  # may have left before the reset did
            if not fresh:  # the reset did not arrive: it is still where it was
                if now - rec.sent_ns >= self.resend_ns:
                    self._command(view, NMTCommandId.NMT_RESET_NODE, now)
                    view.commanded = None
                return
        elif not fresh:
            # booted by an earlier MN (or its reset was lost): start it from its reset
            log.info("CN %d answers in %s: resetting it before booting it", view.spec.node_id,
                     state.name if state is not None else f"0x{ident.nmt_status:02X}")
            self.reset(view, "not in a boot state at identification")
            return
        if not self._identity_ok(view, ident, rec):
            return
        view.ident = ident
        view.loss_pres.count = 0
        rec.reached = _RANK.get(state, -1) if state is not None else -1
        self._start_error_signalling(view.spec.node_id, rec)
        log.info("CN %d identified (%s, state %s)", view.spec.node_id, ident.host_name or "?",
                 view.state.name)
        configure = self.mn.hooks.configure
        fut = configure(view.spec.node_id) if configure is not None else None
        if fut is None:
            self._configured(view, now)
            return
        view.config_future = fut
        self._enter(view, Step.CONFIGURE, now)

    def _identity_ok(self, view: CnView, ident: fr.IdentResponse, rec: CnBootState) -> bool:
        spec = view.spec
        wrong = tuple((name, obj, want, got) for name, obj, want, got in (
            ("DeviceType", "0x1F84", spec.device_type, ident.device_type),
            ("VendorId", "0x1F85", spec.vendor_id, ident.vendor_id),
            ("ProductCode", "0x1F86", spec.product_code, ident.product_code),
            ("RevisionNo", "0x1F87", spec.revision_number, ident.revision_number),
            ("SerialNo", "0x1F88", spec.serial_number, ident.serial_number),
        ) if want and want != got)
        if not wrong:
            if rec.mismatch is not None:
                log.info("CN %d: identity now as expected", spec.node_id)
            rec.mismatch = None
            return True
        if wrong != rec.mismatch:
            rec.mismatch = wrong
            log.error("CN %d identity mismatch, not booted: %s (0 in the list: not checked)",
                      spec.node_id, "; ".join(f"{name} expected 0x{want:08X} ({obj}/{spec.node_id})"
                                              f", received 0x{got:08X}"
                                              for name, obj, want, got in wrong))
            self._event(spec.node_id, "identity mismatch")
        return False

    # -- error signalling (DS 301 §6.5) ----------------------------------------------------------
    def _start_error_signalling(self, node: int, rec: CnBootState) -> None:
        rec.errsig, rec.er, rec.errsig_requests = ErrSig.WAIT_EC1, True, 0
        self._want_status(node, True)

    def _error_signalling(self, view: CnView, rec: CnBootState, ec: bool) -> None:
        """One StatusResponse's EC, as openPOWERLINK's MN takes it."""
        node = view.spec.node_id
        if rec.errsig == ErrSig.WAIT_EC1:
            self._want_status(node, True)
            if ec and rec.errsig_requests > 0:  # EC = 1 on a second ER = 1 at least
                rec.errsig, rec.er, rec.errsig_requests = ErrSig.WAIT_EC0, False, 0
            else:
                rec.errsig_requests += 1
        elif rec.errsig == ErrSig.WAIT_EC0:
            if not ec:
                rec.errsig = ErrSig.READY
                self._want_status(node, False)
                log.info("CN %d: error signalling initialised", node)
            elif rec.errsig_requests > ERRSIG_WAIT_EC0_REQUESTS:
                self._start_error_signalling(node, rec)
            else:
                rec.errsig_requests += 1
                self._want_status(node, True)
        elif ec:  # READY, and EC = 1: the CN was reset since; initialise again
            log.info("CN %d: EC = 1, it was reset; error signalling starts over", node)
            self._start_error_signalling(node, rec)

    def status_request(self, cycle: int) -> tuple[int, bool] | None:
        """A CN whose error signalling wants a StatusRequest now, and its ER flag (the MN's
        scheduler asks once per cycle; each CN at most every other cycle)."""
        for node in self.status_wanted:
            rec = self.cn[node]
            if cycle >= rec.status_not_before and rec.step != Step.RESET:
                self._want_status(node, False)
                rec.status_not_before = cycle + 2
                return node, rec.er
        return None

    def er(self, node: int) -> bool:
        """The ER flag of a StatusRequest to ``node``."""
        rec = self.cn.get(node)
        return rec.er if rec is not None else False

    def on_status(self, view: CnView, frame: fr.StatusResponse) -> None:
        rec = self.cn[view.spec.node_id]
        if rec.step == Step.RESET:
            return  # what it says may predate the reset; it identifies itself again
        self._error_signalling(view, rec, frame.ec)
        if frame.nmt_status in _STATES and frame.nmt_status != view.state:
            view.state = NMTState(frame.nmt_status)
            self.changed.add(view.spec.node_id)
        view.rs = frame.rs
        if frame.rs:
            self.mn.attention.add(view.spec.node_id)

    # -- once per cycle -----------------------------------------------------------------------
    def _configured(self, view: CnView, now: int) -> None:
        view.config_future = None
        self._enter(view, Step.WAIT_PREOP2, now)
        self._event(view.spec.node_id, "identified")

    def _cn_step(self, view: CnView, rec: CnBootState, mn_state: NMTState, now: int) -> None:
        step = rec.step
        if step == Step.IDENTIFY:
            return
        if step == Step.OPERATIONAL:  # the steady state, every cycle: only watch for a fall
            rank = _RANK.get(view.state, -1)
            if 0 <= rank < rec.reached:
                log.warning("CN %d fell back to %s (boot step %s): booting it again from "
                            "PRE_OPERATIONAL_2", view.spec.node_id, view.state.name, step.name)
                rec.reached = rank
                self._enter(view, Step.WAIT_PREOP2, now)
            return
        timeout = self._timeout.get(step, 0)
        if step == Step.RESET:
            if timeout and now - rec.sent_ns >= timeout:  # no answer: send the reset again
                rec.timeouts[step.name] = rec.timeouts.get(step.name, 0) + 1
                self._command(view, NMTCommandId.NMT_RESET_NODE, now)
                view.commanded = None
            return
        if step == Step.CONFIGURE:
            fut = view.config_future
            if fut is not None and fut.done():
                exc = fut.exception()
                if exc is None:
                    log.info("CN %d configured", view.spec.node_id)
                    self._configured(view, now)
                else:
                    log.error("CN %d configuration failed: %s; resetting it", view.spec.node_id,
                              exc)
                    self.reset(view, f"configuration failed: {exc}")
            elif timeout and now - rec.since_ns >= timeout:
                self._timed_out(view, rec, "configuration timed out (0x1F89/8)")
            return
        rank = _RANK.get(view.state, -1)
        if rank >= 0:
            if rank < rec.reached and rec.reached > _RANK[S.PRE_OPERATIONAL_2]:
                # it lost the SoC (NMT_CT11) or was stopped: configured still, so it is led
                # through BOOT_STEP2 again, each step with its timeout
                log.warning("CN %d fell back to %s (boot step %s): booting it again from "
                            "PRE_OPERATIONAL_2", view.spec.node_id, view.state.name, step.name)
                rec.reached = rank
                self._enter(view, Step.WAIT_PREOP2, now)
                return
            rec.reached = max(rec.reached, rank)
        if mn_state not in _ISOCHRONOUS_MN:
            # no SoC yet: the CN cannot reach PRE_OPERATIONAL_2, its timeout has not begun
            rec.since_ns = rec.sent_ns = now
            return
        if step == Step.WAIT_PREOP2:
            if view.state == S.PRE_OPERATIONAL_2:
                self._enter(view, Step.ENABLE_RTO, now)
                self._command(view, NMTCommandId.NMT_ENABLE_READY_TO_OPERATE, now)
            elif timeout and now - rec.since_ns >= timeout:
                self._timed_out(view, rec, "no PRE_OPERATIONAL_2 (0x1F89/4)")
        elif step == Step.ENABLE_RTO:
            if view.state == S.READY_TO_OPERATE:
                self._enter(view, Step.WAIT_START, now)
            elif timeout and now - rec.since_ns >= timeout:
                self._timed_out(view, rec, "no READY_TO_OPERATE (0x1F89/5)")
            elif now - rec.sent_ns >= self.resend_ns:
                self._command(view, NMTCommandId.NMT_ENABLE_READY_TO_OPERATE, now)
        elif step == Step.WAIT_START:
            if mn_state != S.PRE_OPERATIONAL_2:
                self._enter(view, Step.START, now)
                self._command(view, NMTCommandId.NMT_START_NODE, now)
        elif step == Step.START:
            if view.state == S.OPERATIONAL:
                self._enter(view, Step.OPERATIONAL, now)
                self._event(view.spec.node_id, "operational")
            elif timeout and now - rec.since_ns >= timeout:
                self._timed_out(view, rec, "no OPERATIONAL (0x1F89/9)")
            elif now - rec.sent_ns >= self.resend_ns:
                self._command(view, NMTCommandId.NMT_START_NODE, now)

    def step(self) -> None:
        """The boot-up's work of one cycle (after the asynchronous phase)."""
        mn = self.mn
        st = mn.nmt.state
        if self.stepping or self.changed:
            now = mono_ns()
            recs, views = self.cn, mn.cns
            # in node order, as the CNs are polled; a step may move a CN in or out of the set
            for node in sorted(self.stepping | self.changed):
                self._cn_step(views[node], recs[node], st, now)
            self.changed.clear()
        if st not in _BOOTING_MN:
            return
        mandatory = [v for v in mn.cns.values() if v.spec.mandatory]
        if st == S.PRE_OPERATIONAL_1:
            if all(v.boot in (CnBoot.IDENTIFIED, CnBoot.OPERATIONAL) for v in mandatory):
                mn.nmt.handle(NmtEvent.MANDATORY_CNS_IDENTIFIED)
        elif st == S.PRE_OPERATIONAL_2 and all(
                self.cn[v.spec.node_id].step in (Step.WAIT_START, Step.START, Step.OPERATIONAL)
                for v in mandatory):
            mn.nmt.handle(NmtEvent.MANDATORY_CNS_READY)
        elif st == S.READY_TO_OPERATE and all(
                self.cn[v.spec.node_id].step == Step.OPERATIONAL for v in mandatory):
            mn.nmt.handle(NmtEvent.START_OPERATION)
