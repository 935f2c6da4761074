"""The 2-axis servo drive (ACOPOS micro in the paper) as a step function, one call per cycle.

Each axis has its own CiA 402 state machine (cia402), its own Axis (axis) and homing; the module
shares a command watchdog and the hard-wired STO input. The CN stage maps these fields to PDOs:
RPDO (from the MN): controlword 0x6040, modes of operation 0x6060, target position 0x607A per axis;
TPDO (to the MN): statusword 0x6041, modes display 0x6061, position actual 0x6064, velocity
actual 0x606C, following error actual 0x60F4, error code 0x603F per axis (axis 2 at +0x800).

Positions on the bus are in the drive's position frame (encoder reading after homing); the plant
gets the physical arm angles (`DriveOutputs.arm_rad`). At power-up the incremental encoder reads
0 wherever the arm stands; homing method 37 ("on the current position", formerly 35) sets the
reading to the home offset 0x607C. The arms power up parked in a known pose (by default the pose
with the TCP at the table centre), so homing there with home offset = that pose makes bus and
physical angles agree.

Modes (0x6060): profile position (1), each target a point to move to and stop on, through the
axis's profile generator; homing (6); cyclic synchronous position (8), each cycle's target the
set position itself, interpolated over the cycle with its speed fed forward (the MN's set-point
generator shapes the motion: appliances/mn_panel/motion.py). Statusword bit 12 is the set-point
acknowledge in PP, "following the target" in CSP and "homing attained" in homing mode.

Commands: `DriveInputs.valid` says whether this cycle's RPDO is fresh (the CN is OPERATIONAL
and its PReq arrived). Invalid cycles are ignored (last controlword and target kept); after
`command_timeout_cycles` of them in a row every enabled axis makes a quick stop (abort connection
option 0x6007 = 3), transition 11, and then follows its quick stop option code.
Controlword bit 8 (halt) is not implemented: an MN stops an axis by holding its target.

STO: `DriveInputs.sto` True means the safety relay has removed the STO supply. Torque goes
off in the same cycle whatever the state or command; enabled axes drop to SWITCH_ON_DISABLED
(a fault reaction in progress ends in FAULT) and cannot leave it (transition 2 refused) while STO
stays active. Statusword bit 14 shows it.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import NamedTuple

from appliances.cn_drive.axis import (MODE_BRAKE, MODE_CYCLIC, MODE_OFF, MODE_POSITION, Axis,
                                     AxisParams)
from appliances.common import cia402
from appliances.common.cia402 import CW, SW, ErrorCode, ModeOfOperation, State

#: homing method 0x6098 implemented: current position becomes the home offset
HOMING_METHOD_CURRENT_POSITION = 37

N_AXES = 2


def _parked_pose() -> tuple[float, float]:
    from appliances.common import fivebar

    g = fivebar.FiveBarGeometry()
    return fivebar.inverse(g, *fivebar.table_to_robot(g, fivebar.TABLE_X_MM / 2, fivebar.TABLE_Y_MM / 2))


@dataclass(frozen=True, slots=True)
class DriveConfig:
    """Parameters of the drive module (both axes)."""

    axes: tuple[AxisParams, ...] = (AxisParams(), AxisParams())
    #: physical arm angles at power-up, rad (the parked pose)
    initial_arm_rad: tuple[float, ...] = field(default_factory=_parked_pose)
    #: home offset 0x607C per axis, rad: position after homing on the current position
    home_offset_rad: tuple[float, ...] = field(default_factory=_parked_pose)
    #: consecutive cycles without a valid command before the quick stop
    command_timeout_cycles: int = 3
    #: quick stop option code 0x605A (2: stop, then SWITCH_ON_DISABLED; 6: stop and hold)
    quick_stop_option: int = 2
    #: fault/state events kept for inspection
    event_log_size: int = 256

    def __post_init__(self) -> None:
        for name in ("axes", "initial_arm_rad", "home_offset_rad"):
            if len(getattr(self, name)) != N_AXES:
                raise ValueError(f"{name} needs {N_AXES} entries, got {len(getattr(self, name))}")
        if self.command_timeout_cycles < 1:
            raise ValueError("command_timeout_cycles must be >= 1")
        if self.quick_stop_option not in cia402.QUICK_STOP_OPTIONS:
            raise ValueError(f"quick_stop_option must be one of {cia402.QUICK_STOP_OPTIONS}")


class AxisCommand(NamedTuple):
    """One axis's RPDO fields."""

    controlword: int = 0
    mode: int = ModeOfOperation.PROFILE_POSITION
    target: float = 0.0  # rad, drive position frame


class DriveInputs(NamedTuple):
    """What reaches the drive in one cycle."""

    valid: bool  # this cycle's RPDO is fresh
    axes: tuple[AxisCommand, ...]
    sto: bool = False  # True: STO demanded (safety relay open), torque off
    blocked: tuple[bool, ...] = (False, False)  # plant: arm mechanically blocked


class AxisStatus(NamedTuple):
    """One axis's TPDO fields."""

    statusword: int
    mode_display: int
    position: float  # rad, drive position frame (0x6064)
    velocity: float  # rad/s (0x606C)
    following_error: float  # rad (0x60F4)
    error_code: int  # 0x603F


class DriveOutputs(NamedTuple):
    axes: tuple[AxisStatus, ...]
    arm_rad: tuple[float, ...]  # physical arm angles, for the plant
    sto_active: bool


class DriveEvent(NamedTuple):
    """A state change of one axis: (cycle, axis, old, new, CiA 402 transition number, cause)."""

    cycle: int
    axis: int
    old: State
    new: State
    transition: int  # 0: not a numbered transition (STO)
    cause: str


@dataclass(slots=True)
class DriveCounters:
    """Observable counts since power-up."""

    cycles: int = 0
    invalid_cycles: int = 0
    command_timeouts: int = 0  # watchdog quick stops (counted once per timeout)
    following_error_faults: int = 0
    sto_activations: int = 0  # rising edges of the STO demand
    bad_mode: int = 0  # cycles with an unsupported 0x6060 value (ignored)


# plain ints for the per-cycle path (IntFlag arithmetic allocates enum members)
_SW_BASE = tuple(
    int(cia402.SW_STATE_VALUE[s] | (0 if s is State.NOT_READY_TO_SWITCH_ON else SW.VOLTAGE_ENABLED)
        | SW.REMOTE)
    for s in State)
_SW_LIMIT, _SW_STO, _SW_REACHED = int(SW.INTERNAL_LIMIT_ACTIVE), int(SW.MS_14), int(SW.TARGET_REACHED)
_SW_12, _SW_13 = int(SW.OMS_12), int(SW.OMS_13)
_CW_HOMING_START = int(CW.OMS_4)
_FAULT_RESET = cia402.Command.FAULT_RESET
# enum members bound once: `x is State.FOO` costs a class attribute look-up every cycle
_NRTSO, _SOD, _RTSO, _SO, _OE, _QSA, _FRA, _FAULT_STATE = State
_MODES = frozenset(int(m) for m in ModeOfOperation)
_PP, _HOMING = int(ModeOfOperation.PROFILE_POSITION), int(ModeOfOperation.HOMING)
_CSP = int(ModeOfOperation.CYCLIC_SYNC_POSITION)
_STO_DROP = frozenset({State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED,
                       State.QUICK_STOP_ACTIVE})


class AxisDrive:
    """CiA 402 device control + homing around one Axis."""

    __slots__ = ("index", "axis", "state", "prev_cw", "mode", "homed", "enc_offset",
                 "home_offset", "error_code", "qs_stays", "qs_option", "_drive", "setpoint_ack")

    def __init__(self, drive: Drive, index: int, params: AxisParams, arm_rad: float,
                 home_offset: float, qs_option: int) -> None:
        self._drive = drive
        self.index = index
        self.axis = Axis(params, arm_rad)
        self.state = _NRTSO
        self.prev_cw = 0
        self.mode = _PP
        self.homed = False
        self.enc_offset = -arm_rad  # incremental encoder reads 0 at power-up
        self.home_offset = home_offset
        self.error_code = int(ErrorCode.NO_ERROR)
        self.qs_option = qs_option
        self.qs_stays = cia402.QUICK_STOP_STAYS[qs_option]
        self.setpoint_ack = False

    def _go(self, new: State, transition: int, cause: str) -> None:
        d = self._drive
        d.events.append(DriveEvent(d.counters.cycles, self.index, self.state, new, transition, cause))
        self.state = new

    def step(self, dt: float, cmd: AxisCommand | None, timed_out: bool, sto: bool) -> AxisStatus:
        ax = self.axis
        state = self.state
        self.setpoint_ack = False
        if state is _NRTSO:
            self._go(_SOD, cia402.T_AUTO_INIT, "initialised")
            state = self.state
        homing_start = False
        if cmd is not None:
            cw = cmd.controlword
            command = cia402.decode_command(cw, self.prev_cw)
            homing_start = bool(cw & _CW_HOMING_START and not self.prev_cw & _CW_HOMING_START)
            self.prev_cw = cw
            if cmd.mode != self.mode:
                if cmd.mode in _MODES:
                    self.mode = cmd.mode
                else:
                    self._drive.counters.bad_mode += 1
            # with STO active only a fault reset is obeyed (no way back toward torque)
            if not sto or command is _FAULT_RESET:
                new, t = cia402.transition(state, command, self.qs_option)
                if t:
                    self._go(new, t, command.name)
                    state = new
        elif timed_out and state is _OE:
            self._go(_QSA, 11, "command timeout")
            state = self.state
        if sto:
            if state in _STO_DROP:
                self._go(_SOD, 0, "STO")
                state = self.state
            elif state is _FRA:
                self._go(_FAULT_STATE, cia402.T_FAULT_REACTION_DONE, "STO")
                state = self.state

        # motion for this cycle
        if state is _OE:
            mode = self.mode
            if mode == _PP or mode == _CSP:
                # PP: a new target to move to; CSP: this cycle's set position
                if cmd is not None:
                    ax.set_target(cmd.target - self.enc_offset)
                    self.setpoint_ack = True
                elif mode == _CSP:
                    # a missing set position: carried on at the last cycle's speed (until the
                    # command timeout stops the axis), not held: a set position that stopped
                    # dead and jumped ahead on the next PReq tripped the following error
                    ax.extrapolate(dt)
            elif homing_start:
                self.enc_offset = self.home_offset - ax.p_act
                self.homed = True
                ax.hold()
            else:
                ax.hold()
            ax.step(dt, MODE_CYCLIC if mode == _CSP else MODE_POSITION)
            if ax.check_following_error(dt):
                self.error_code = int(ErrorCode.FOLLOWING_ERROR)
                self._drive.counters.following_error_faults += 1
                self._go(_FRA, cia402.T_FAULT, "following error")
        elif state is _QSA:
            if ax.v_act != 0.0 or not self.qs_stays:
                ax.step(dt, MODE_BRAKE)
                if ax.v_act == 0.0 and not self.qs_stays:
                    self._go(_SOD, cia402.T_QUICK_STOP_DONE, "quick stop done")
            else:
                ax.step(dt, MODE_POSITION)  # option 6: hold where it stopped
        elif state is _FRA:
            ax.step(dt, MODE_BRAKE)
            if ax.v_act == 0.0:
                self._go(_FAULT_STATE, cia402.T_FAULT_REACTION_DONE, "fault reaction done")
        else:
            ax.step(dt, MODE_OFF)
        state = self.state
        if state is _SOD:
            self.error_code = 0  # a fault reset (transition 15) clears 0x603F

        sw = _SW_BASE[state]
        if ax.limited:
            sw |= _SW_LIMIT
        if sto:
            sw |= _SW_STO
        if state is _OE or state is _QSA:
            if ax.target_reached():
                sw |= _SW_REACHED
        if self.mode == _HOMING:
            if self.homed:
                sw |= _SW_12
        else:
            if self.setpoint_ack:
                sw |= _SW_12
            fe = ax.p_set - ax.p_act
            w = ax.p.following_error_window
            if fe > w or fe < -w:
                sw |= _SW_13
        off = self.enc_offset
        return AxisStatus(sw, self.mode, ax.p_act + off, ax.v_act, ax.p_set - ax.p_act,
                          self.error_code)


class Drive:
    """Two axes, one watchdog, one STO input. step() once per POWERLINK cycle."""

    def __init__(self, config: DriveConfig | None = None) -> None:
        self.config = config = config or DriveConfig()
        self.counters = DriveCounters()
        self.events: deque[DriveEvent] = deque(maxlen=config.event_log_size)
        self.axes = tuple(
            AxisDrive(self, i, config.axes[i], config.initial_arm_rad[i], config.home_offset_rad[i],
                      config.quick_stop_option)
            for i in range(N_AXES))
        self._missed = 0
        self._sto_prev = False

    def step(self, dt_s: float, inputs: DriveInputs) -> DriveOutputs:
        """Advance one cycle of dt_s seconds with this cycle's inputs."""
        if not (dt_s > 0.0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be a positive number of seconds, got {dt_s!r}")
        c = self.counters
        c.cycles += 1
        sto = bool(inputs.sto)
        if sto and not self._sto_prev:
            c.sto_activations += 1
        self._sto_prev = sto
        timed_out = False
        if inputs.valid:
            self._missed = 0
        else:
            c.invalid_cycles += 1
            self._missed += 1
            if self._missed == self.config.command_timeout_cycles:
                timed_out = True
                c.command_timeouts += 1
        b0, b1 = inputs.blocked
        a0, a1 = self.axes
        a0.axis.blocked, a1.axis.blocked = b0, b1
        if inputs.valid:
            c0, c1 = inputs.axes
        else:
            c0 = c1 = None
        s0 = a0.step(dt_s, c0, timed_out, sto)
        s1 = a1.step(dt_s, c1, timed_out, sto)
        return DriveOutputs((s0, s1), (a0.axis.p_act, a1.axis.p_act), sto)

    @property
    def commands_timed_out(self) -> bool:
        return self._missed >= self.config.command_timeout_cycles
