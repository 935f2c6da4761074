"""The cabinet's safety chain: two E-stops -> safety relay -> STO of the drive + valve supply.

The relay is modelled as a stop-category-0 safety relay with manual reset (an EN ISO 13850
E-stop function, EN 60204-1 stop category 0): pressing either E-stop opens its enabling contacts
in the same cycle, which removes the drive's STO supply (torque off at once) and the valves'
supply (all valves close). It closes again only when both E-stops are released AND a reset is
given afterwards, as a rising edge of the reset button: a reset pressed while a stop is still
pressed, or held down while it is released, does not restart anything. After power-up the relay
is open and needs the same reset (manual start).

Inputs arrive as the I/O image byte (io_image: NC E-stop contacts, so a broken wire is a stop).
Nothing here depends on the PLC program or the network: the MN only reads the relay's state.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

from appliances.cn_io.io_image import (
    ESTOP_CABINET_OK_BIT, ESTOP_ROBOT_OK_BIT, RELAY_CLOSED_BIT, RESET_BIT, VALVE_MASK,
)
from appliances.cn_io.process_data import RelayState

_BOTH_OK = ESTOP_CABINET_OK_BIT | ESTOP_ROBOT_OK_BIT


class SafetyOutputs(NamedTuple):
    state: RelayState
    closed: bool  # enabling contacts closed
    sto: bool  # STO demanded from the drive (= not closed)
    input_byte: int  # the input image with the relay state bit filled in


class SafetyEvent(NamedTuple):
    cycle: int
    old: RelayState
    new: RelayState
    cause: str


@dataclass(slots=True)
class SafetyCounters:
    cycles: int = 0
    trips: int = 0  # RUN -> STOPPED
    resets: int = 0  # AWAIT_RESET -> RUN
    resets_refused: int = 0  # reset edges while an E-stop was pressed


_STOPPED, _AWAIT, _RUN = RelayState


class SafetyRelay:
    """Step once per cycle (or on every input change): step(dt_s, input_byte) -> SafetyOutputs."""

    def __init__(self, event_log_size: int = 64) -> None:
        self.state = _STOPPED
        self._reset_prev = True  # a reset held at power-up is not an edge
        self.counters = SafetyCounters()
        self.events: deque[SafetyEvent] = deque(maxlen=event_log_size)

    def _go(self, new: RelayState, cause: str) -> None:
        self.events.append(SafetyEvent(self.counters.cycles, self.state, new, cause))
        self.state = new

    def step(self, dt_s: float, inputs: int) -> SafetyOutputs:
        """Advance with the contacts as they are now (inputs: io_image input byte; bit 3 ignored).

        dt_s is not needed by a category-0 stop (it acts in the same step); it keeps the
        interface of the other per-cycle models.
        """
        c = self.counters
        c.cycles += 1
        released = inputs & _BOTH_OK == _BOTH_OK
        reset = bool(inputs & RESET_BIT)
        edge = reset and not self._reset_prev
        self._reset_prev = reset
        state = self.state
        if not released:
            if state is _RUN:
                c.trips += 1
                self._go(_STOPPED, self._which(inputs))
            elif state is _AWAIT:
                self._go(_STOPPED, self._which(inputs))
            if edge:
                c.resets_refused += 1
        elif state is _STOPPED:
            # the reset must come after the release: an edge in this very step is not taken
            self._go(_AWAIT, "E-stops released")
            if edge:
                c.resets_refused += 1
        elif state is _AWAIT and edge:
            c.resets += 1
            self._go(_RUN, "reset")
        closed = self.state is _RUN
        byte = (inputs & ~RELAY_CLOSED_BIT & 0xFF) | (RELAY_CLOSED_BIT if closed else 0)
        return SafetyOutputs(self.state, closed, not closed, byte)

    @staticmethod
    def _which(inputs: int) -> str:
        names = [n for n, bit in (("cabinet", ESTOP_CABINET_OK_BIT), ("robot", ESTOP_ROBOT_OK_BIT))
                 if not inputs & bit]
        return "E-stop " + " + ".join(names) + " pressed"


def gate_outputs(output_word: int, relay_closed: bool) -> int:
    """The outputs that reach the valves: the relay's contacts feed the valve supply, so with the
    relay open every valve is off whatever the PLC commands. The table light is not on the
    safety supply."""
    return output_word if relay_closed else output_word & ~VALVE_MASK
