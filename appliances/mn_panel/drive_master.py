"""The MN's side of CiA 402 device control, one axis: statusword in, controlword and mode out.

What a PLC's motion block does every cycle: read the axis's state from its statusword and send
the command that moves it one step toward OPERATION_ENABLED (Shutdown -> Switch on -> Enable
operation, CiA 402 transitions 2, 3, 4), reset a fault (a 0 -> 1 edge of controlword bit 7,
transition 15, then again after a hold-off while the fault persists), and home the axis once
when it needs it: in OPERATION_ENABLED it selects homing mode (0x6060 = 6) and reads statusword
bit 12 ("homing attained") under modes display 6; if clear it starts homing (a 0 -> 1 edge of
bit 4), then selects its follow mode, profile position (1) or cyclic synchronous position (8)
(`follow`, which the panel may change at any time). A drive that kept its homing (the CN was
only reset) is not homed twice; a new drive (process restarted) is. The check is repeated each
time the axis is enabled again.

Per cycle this is a few integer comparisons; the state decoding is one table look-up.
"""
from __future__ import annotations

from appliances.common import cia402
from appliances.common.cia402 import CONTROLWORD, Command, ModeOfOperation, State

#: State of every statusword pattern over bits 0..6 (None: no CiA 402 state)
STATE_OF: tuple[State | None, ...] = tuple(
    next((s for s in State if sw & cia402.SW_STATE_MASK[s] == cia402.SW_STATE_VALUE[s]), None)
    for sw in range(128))

CW_SHUTDOWN = CONTROLWORD[Command.SHUTDOWN]
CW_SWITCH_ON = CONTROLWORD[Command.SWITCH_ON]
CW_ENABLE = CONTROLWORD[Command.ENABLE_OPERATION]
CW_FAULT_RESET = CONTROLWORD[Command.FAULT_RESET]
CW_HOMING_START = int(cia402.CW.OMS_4)
SW_HOMING_ATTAINED = int(cia402.SW.OMS_12)
PP, HOMING = int(ModeOfOperation.PROFILE_POSITION), int(ModeOfOperation.HOMING)
CSP = int(ModeOfOperation.CYCLIC_SYNC_POSITION)
#: cycles between two fault reset edges while the fault stays
FAULT_RESET_HOLDOFF = 100
#: cycles after a homing start edge before another one (the PRes shows a command's effect a
#: cycle or two later: a second edge would home twice)
HOMING_RETRY_CYCLES = 10

_SOD, _RTSO, _SO, _OE, _QSA, _FAULT = (State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON,
                                       State.SWITCHED_ON, State.OPERATION_ENABLED,
                                       State.QUICK_STOP_ACTIVE, State.FAULT)


class AxisMaster:
    """Drives one axis's state machine from the MN. step() once per cycle."""

    __slots__ = ("cw", "mode", "follow", "homed", "state", "fault_resets", "_holdoff")

    def __init__(self, follow: int = PP) -> None:
        self.cw = 0
        self.mode = PP
        #: the mode targets are followed in once homed: PP or CSP
        self.follow = follow
        self.homed = False
        self.state: State | None = None
        self.fault_resets = 0
        self._holdoff = 0  # cycles before the next fault reset / homing start edge

    def step(self, statusword: int, display: int | None, enable: bool,
             fault_reset: bool) -> tuple[int, int]:
        """(controlword, mode of operation) for this cycle's PReq."""
        st = self.state = STATE_OF[statusword & 0x7F]
        if self._holdoff:
            self._holdoff -= 1
        if st is _OE:
            if not enable:
                cw = CW_SHUTDOWN
            elif self.homed:
                cw = CW_ENABLE
                self.mode = self.follow
            elif self.mode != HOMING:
                self.mode = HOMING  # first ask: does it need homing?
                cw = CW_ENABLE
            elif display is not None and display != HOMING:
                cw = CW_ENABLE  # mode change not shown yet
            elif statusword & SW_HOMING_ATTAINED:
                self.homed = True
                self.mode = self.follow
                cw = CW_ENABLE
            elif not self._holdoff:
                self._holdoff = HOMING_RETRY_CYCLES
                cw = CW_ENABLE | CW_HOMING_START
            else:  # bit 4 dropped: a retry makes a new edge
                cw = CW_ENABLE
        else:
            self.homed = False  # check again on the next enable
            if self.mode == HOMING:
                self.mode = self.follow
            if st is _FAULT:
                if fault_reset and not self._holdoff and not self.cw & CW_FAULT_RESET:
                    cw = CW_FAULT_RESET
                    self.fault_resets += 1
                    self._holdoff = FAULT_RESET_HOLDOFF
                else:
                    cw = 0
            elif not enable:
                cw = CW_SHUTDOWN
            elif st is _SOD:
                cw = CW_SHUTDOWN
            elif st is _RTSO:
                cw = CW_SWITCH_ON
            elif st is _SO or st is _QSA:
                cw = CW_ENABLE  # QSA: transition 16 where the drive allows it
            else:  # NOT_READY, FAULT_REACTION_ACTIVE, or no state: wait
                cw = CW_SHUTDOWN
        self.cw = cw
        return cw, self.mode

    @property
    def ready(self) -> bool:
        """Enabled and homed: targets from the panel are followed."""
        return self.state is _OE and self.homed

    def following(self, display: int | None) -> bool:
        """Ready, and the drive shows the follow mode (a mode change takes it a cycle or two):
        in CSP a target is a set position, which only a drive in CSP may be given."""
        return self.state is _OE and self.homed and (display is None or display == self.follow)
