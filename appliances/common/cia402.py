"""CiA 402 (IEC 61800-7-201) drive state machine: controlword -> command -> transition -> statusword.

Declared as data: the controlword decoding, the transition table (numbered as in the standard's
state diagram) and the statusword state patterns are tables over enums; the drive model asks
`transition(state, command)` once per cycle and never encodes a state by hand. Both ends of
the drive's process data use it: the drive model (cn_drive/drive.py) and the panel's axis masters
(mn_panel/drive_master.py), so the words on the bus mean the same to each.

Objects (per axis; the second axis of a multi-axis drive uses index + 0x800, as CiA 402 does):
0x6040 controlword, 0x6041 statusword, 0x6060 modes of operation, 0x6061 modes display,
0x603F error code, 0x605A quick stop option code, 0x6007 abort connection option code.
"""
from __future__ import annotations

from enum import IntEnum, IntFlag


class State(IntEnum):
    """The eight states of the CiA 402 power drive state machine."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


class Command(IntEnum):
    """Device control commands, decoded from controlword bits 0..3 (and bit 7 for fault reset)."""

    NONE = 0  # nothing new (used internally; never decoded from a controlword)
    SHUTDOWN = 1  # 0xxx x110
    SWITCH_ON = 2  # 0xxx 0111 (in OPERATION_ENABLED: "Disable operation")
    ENABLE_OPERATION = 3  # 0xxx 1111 (also "Switch on + enable operation")
    DISABLE_VOLTAGE = 4  # 0xxx xx0x
    QUICK_STOP = 5  # 0xxx x01x
    FAULT_RESET = 6  # bit 7 rising edge


class CW(IntFlag):
    """Controlword 0x6040 bits."""

    SWITCH_ON = 1 << 0
    ENABLE_VOLTAGE = 1 << 1
    QUICK_STOP = 1 << 2  # active low: 0 requests a quick stop
    ENABLE_OPERATION = 1 << 3
    OMS_4 = 1 << 4  # operation mode specific; homing mode: homing operation start
    OMS_5 = 1 << 5
    OMS_6 = 1 << 6
    FAULT_RESET = 1 << 7
    HALT = 1 << 8


class SW(IntFlag):
    """Statusword 0x6041 bits."""

    READY_TO_SWITCH_ON = 1 << 0
    SWITCHED_ON = 1 << 1
    OPERATION_ENABLED = 1 << 2
    FAULT = 1 << 3
    VOLTAGE_ENABLED = 1 << 4
    QUICK_STOP = 1 << 5  # active low: 0 while a quick stop is active
    SWITCH_ON_DISABLED = 1 << 6
    WARNING = 1 << 7
    REMOTE = 1 << 9
    TARGET_REACHED = 1 << 10
    INTERNAL_LIMIT_ACTIVE = 1 << 11
    OMS_12 = 1 << 12  # homing: homing attained; PP: set-point acknowledge; CSP: following
    OMS_13 = 1 << 13  # homing: homing error; profile position: following error
    MS_14 = 1 << 14  # manufacturer specific; here: STO (safe torque off) active


#: statusword state pattern per state: (mask, value) over bits 0,1,2,3,5,6
SW_STATE_MASK: dict[State, int] = {
    State.NOT_READY_TO_SWITCH_ON: 0x4F, State.SWITCH_ON_DISABLED: 0x4F,
    State.READY_TO_SWITCH_ON: 0x6F, State.SWITCHED_ON: 0x6F, State.OPERATION_ENABLED: 0x6F,
    State.QUICK_STOP_ACTIVE: 0x6F, State.FAULT_REACTION_ACTIVE: 0x4F, State.FAULT: 0x4F,
}
SW_STATE_VALUE: dict[State, int] = {
    State.NOT_READY_TO_SWITCH_ON: 0x00,  # x0xx 0000
    State.SWITCH_ON_DISABLED: 0x40,  # x1xx 0000
    State.READY_TO_SWITCH_ON: 0x21,  # x01x 0001
    State.SWITCHED_ON: 0x23,  # x01x 0011
    State.OPERATION_ENABLED: 0x27,  # x01x 0111
    State.QUICK_STOP_ACTIVE: 0x07,  # x00x 0111
    State.FAULT_REACTION_ACTIVE: 0x0F,  # x0xx 1111
    State.FAULT: 0x08,  # x0xx 1000
}


def decode_state(statusword: int) -> State:
    """The state a statusword shows (what an MN does with the TPDO); ValueError if none."""
    for state in State:
        if statusword & SW_STATE_MASK[state] == SW_STATE_VALUE[state]:
            return state
    raise ValueError(f"statusword 0x{statusword:04X} matches no CiA 402 state")


def _decode_low_nibble(cw: int) -> Command:
    if not cw & CW.ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE
    if not cw & CW.QUICK_STOP:
        return Command.QUICK_STOP
    if not cw & CW.SWITCH_ON:
        return Command.SHUTDOWN
    if not cw & CW.ENABLE_OPERATION:
        return Command.SWITCH_ON
    return Command.ENABLE_OPERATION


#: controlword bits 0..3 -> command (the fault-reset edge is handled apart, it needs history)
COMMAND_OF_NIBBLE: tuple[Command, ...] = tuple(_decode_low_nibble(n) for n in range(16))


_FAULT_RESET_BIT = int(CW.FAULT_RESET)


def decode_command(controlword: int, previous_controlword: int) -> Command:
    """The command a controlword gives; FAULT_RESET on a 0 -> 1 edge of bit 7."""
    if controlword & _FAULT_RESET_BIT and not previous_controlword & _FAULT_RESET_BIT:
        return Command.FAULT_RESET
    return COMMAND_OF_NIBBLE[controlword & 0x0F]


#: controlword of each command (what an MN sends; bit 7 for fault reset, the MN clears it after)
CONTROLWORD: dict[Command, int] = {
    Command.SHUTDOWN: 0x06, Command.SWITCH_ON: 0x07, Command.ENABLE_OPERATION: 0x0F,
    Command.DISABLE_VOLTAGE: 0x00, Command.QUICK_STOP: 0x02, Command.FAULT_RESET: 0x80,
}

S, C = State, Command
#: (state, command) -> (next state, transition number in the CiA 402 state diagram). A pair not
#: listed is not a transition of the standard: the state stays (the command is ignored).
#: Transition 3 from READY_TO_SWITCH_ON also fires on ENABLE_OPERATION ("switch on + enable
#: operation"); transition 4 then follows on the next cycle. Transition 16 (QUICK_STOP_ACTIVE ->
#: OPERATION_ENABLED) exists only with quick stop option codes 5..8: see QUICK_STOP_STAYS.
TRANSITIONS: dict[tuple[State, Command], tuple[State, int]] = {
    (S.SWITCH_ON_DISABLED, C.SHUTDOWN): (S.READY_TO_SWITCH_ON, 2),
    (S.READY_TO_SWITCH_ON, C.SWITCH_ON): (S.SWITCHED_ON, 3),
    (S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION): (S.SWITCHED_ON, 3),
    (S.SWITCHED_ON, C.ENABLE_OPERATION): (S.OPERATION_ENABLED, 4),
    (S.OPERATION_ENABLED, C.SWITCH_ON): (S.SWITCHED_ON, 5),  # "Disable operation"
    (S.SWITCHED_ON, C.SHUTDOWN): (S.READY_TO_SWITCH_ON, 6),
    (S.READY_TO_SWITCH_ON, C.QUICK_STOP): (S.SWITCH_ON_DISABLED, 7),
    (S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 7),
    (S.OPERATION_ENABLED, C.SHUTDOWN): (S.READY_TO_SWITCH_ON, 8),
    (S.OPERATION_ENABLED, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 9),
    (S.SWITCHED_ON, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 10),
    (S.SWITCHED_ON, C.QUICK_STOP): (S.SWITCH_ON_DISABLED, 10),
    (S.OPERATION_ENABLED, C.QUICK_STOP): (S.QUICK_STOP_ACTIVE, 11),
    (S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE): (S.SWITCH_ON_DISABLED, 12),
    (S.FAULT, C.FAULT_RESET): (S.SWITCH_ON_DISABLED, 15),
    (S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION): (S.OPERATION_ENABLED, 16),
}
del S, C

#: quick stop option codes (0x605A) this model implements: 2 = stop on the quick stop ramp, then
#: SWITCH_ON_DISABLED (transition 12, the standard's default); 6 = stop on the quick stop ramp and
#: stay in QUICK_STOP_ACTIVE holding position (transition 16 allowed)
QUICK_STOP_OPTIONS = (2, 6)
QUICK_STOP_STAYS = {2: False, 6: True}

#: transition numbers that are not command driven
T_AUTO_INIT = 1  # NOT_READY_TO_SWITCH_ON -> SWITCH_ON_DISABLED when initialised
T_QUICK_STOP_DONE = 12  # QUICK_STOP_ACTIVE -> SWITCH_ON_DISABLED when stopped (option 2)
T_FAULT = 13  # any -> FAULT_REACTION_ACTIVE on a fault
T_FAULT_REACTION_DONE = 14  # FAULT_REACTION_ACTIVE -> FAULT when the reaction has finished

#: states in which the power stage may apply torque
TORQUE_STATES = frozenset({State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE,
                           State.FAULT_REACTION_ACTIVE})


def _plan(stays: bool) -> tuple[tuple[tuple[State, int], ...], ...]:
    # TRANSITIONS flattened to [state][command], so the per-cycle look-up hashes nothing
    return tuple(
        tuple((s, 0) if (s is State.QUICK_STOP_ACTIVE and c is Command.ENABLE_OPERATION
                         and not stays) else TRANSITIONS.get((s, c), (s, 0)) for c in Command)
        for s in State)


_PLANS = {opt: _plan(QUICK_STOP_STAYS[opt]) for opt in QUICK_STOP_OPTIONS}


def transition(state: State, command: Command, quick_stop_option: int = 2) -> tuple[State, int]:
    """(next state, transition number) for a command; (state, 0) when it is not a transition."""
    return _PLANS[quick_stop_option][state][command]


class ModeOfOperation(IntEnum):
    """0x6060 values this drive supports."""

    PROFILE_POSITION = 1  # each cycle's target replaces the last (set-point change immediately)
    HOMING = 6
    CYCLIC_SYNC_POSITION = 8  # each cycle's target is the set position (the MN shapes the motion)


class ErrorCode(IntEnum):
    """0x603F error codes (CiA 402 / DS 301 emergency codes)."""

    NO_ERROR = 0x0000
    FOLLOWING_ERROR = 0x8611
