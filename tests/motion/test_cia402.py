"""CiA 402 state machine: controlword decoding, every (state, command) pair, statusword patterns."""
from __future__ import annotations

import itertools

import pytest

from appliances.common import cia402
from appliances.common.cia402 import Command, State

S, C = State, Command

# The standard's state diagram, written out here independently of the module's table, as
# CiA 402 numbers its transitions: (number, state, command, next state). Every pair not listed
# must leave the state unchanged (an illegal / meaningless command for that state).
TRANSITIONS = [
    (2, S.SWITCH_ON_DISABLED, C.SHUTDOWN, S.READY_TO_SWITCH_ON),
    (3, S.READY_TO_SWITCH_ON, C.SWITCH_ON, S.SWITCHED_ON),
    (3, S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION, S.SWITCHED_ON),
    (4, S.SWITCHED_ON, C.ENABLE_OPERATION, S.OPERATION_ENABLED),
    (5, S.OPERATION_ENABLED, C.SWITCH_ON, S.SWITCHED_ON),
    (6, S.SWITCHED_ON, C.SHUTDOWN, S.READY_TO_SWITCH_ON),
    (7, S.READY_TO_SWITCH_ON, C.QUICK_STOP, S.SWITCH_ON_DISABLED),
    (7, S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    (8, S.OPERATION_ENABLED, C.SHUTDOWN, S.READY_TO_SWITCH_ON),
    (9, S.OPERATION_ENABLED, C.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    (10, S.SWITCHED_ON, C.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    (10, S.SWITCHED_ON, C.QUICK_STOP, S.SWITCH_ON_DISABLED),
    (11, S.OPERATION_ENABLED, C.QUICK_STOP, S.QUICK_STOP_ACTIVE),
    (12, S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    (15, S.FAULT, C.FAULT_RESET, S.SWITCH_ON_DISABLED),
]
EXPECTED = {(a, cmd): (b, n) for n, a, cmd, b in TRANSITIONS}
ONLY_WITH_OPTION_6 = {(S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION): (S.OPERATION_ENABLED, 16)}


@pytest.mark.parametrize("option", [2, 6])
@pytest.mark.parametrize("state, command", list(itertools.product(State, Command)))
def test_every_state_command_pair(state: State, command: Command, option: int) -> None:
    expected = dict(EXPECTED)
    if option == 6:
        expected.update(ONLY_WITH_OPTION_6)
    assert cia402.transition(state, command, option) == expected.get((state, command), (state, 0))


# controlword -> command, from the standard's command table (x = don't care)
@pytest.mark.parametrize("cw, command", [
    (0x06, C.SHUTDOWN), (0x0E, C.SHUTDOWN),  # 0xxx x110
    (0x07, C.SWITCH_ON),  # 0xxx 0111
    (0x0F, C.ENABLE_OPERATION),  # 0xxx 1111
    (0x00, C.DISABLE_VOLTAGE), (0x01, C.DISABLE_VOLTAGE), (0x04, C.DISABLE_VOLTAGE),
    (0x05, C.DISABLE_VOLTAGE), (0x0C, C.DISABLE_VOLTAGE), (0x0D, C.DISABLE_VOLTAGE),  # 0xxx xx0x
    (0x02, C.QUICK_STOP), (0x03, C.QUICK_STOP), (0x0A, C.QUICK_STOP), (0x0B, C.QUICK_STOP),
    (0x7F, C.ENABLE_OPERATION),  # bits 4..6 are mode specific, not part of the command
    (0x106, C.SHUTDOWN),  # halt bit does not change the command
])
def test_controlword_decoding(cw: int, command: Command) -> None:
    assert cia402.decode_command(cw, 0) == command
    assert cia402.decode_command(cw, cw) == command


def test_all_sixteen_nibbles_decode_to_one_command() -> None:
    counts = {c: sum(1 for n in range(16) if cia402.COMMAND_OF_NIBBLE[n] is c) for c in Command}
    # DISABLE_VOLTAGE: bit 1 clear (8 codes); QUICK_STOP: 01x (4); SHUTDOWN: x110 (2); 1 each
    assert counts[C.DISABLE_VOLTAGE] == 8 and counts[C.QUICK_STOP] == 4
    assert counts[C.SHUTDOWN] == 2 and counts[C.SWITCH_ON] == 1 and counts[C.ENABLE_OPERATION] == 1


def test_fault_reset_is_a_rising_edge_of_bit_7() -> None:
    assert cia402.decode_command(0x80, 0x00) is C.FAULT_RESET
    assert cia402.decode_command(0x86, 0x06) is C.FAULT_RESET
    # held: no new edge, the low nibble decides
    assert cia402.decode_command(0x80, 0x80) is C.DISABLE_VOLTAGE
    assert cia402.decode_command(0x86, 0x80) is C.SHUTDOWN


@pytest.mark.parametrize("state, sw", [
    (S.NOT_READY_TO_SWITCH_ON, 0x0000), (S.SWITCH_ON_DISABLED, 0x0040),
    (S.READY_TO_SWITCH_ON, 0x0021), (S.SWITCHED_ON, 0x0023), (S.OPERATION_ENABLED, 0x0027),
    (S.QUICK_STOP_ACTIVE, 0x0007), (S.FAULT_REACTION_ACTIVE, 0x000F), (S.FAULT, 0x0008),
])
def test_statusword_patterns(state: State, sw: int) -> None:
    assert cia402.decode_state(sw) is state
    # bits outside the state pattern (voltage enabled, remote, target reached, ...) do not matter
    assert cia402.decode_state(sw | 0x0010 | 0x0200 | 0x0400 | 0x1000) is state


def test_statusword_with_no_state_refused() -> None:
    with pytest.raises(ValueError, match="matches no CiA 402 state"):
        cia402.decode_state(0x0001)  # ready to switch on without quick stop bit: undefined
