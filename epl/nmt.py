"""NMT state machines of the MN and the CN (EPSG DS 301 §7.1), as tables over enums.

Each transition carries the identifier the standard gives it (NMT_CT4, NMT_MT3, NMT_GT2 ...)
so a trace reads like the specification. Every state change is published as a
:class:`Transition` (old, new, cause) to the listeners, never hidden in a handler.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum, auto
from typing import Callable

from epl.constants import NMTCommandId, NMTState

S = NMTState


class NmtEvent(Enum):
    """What drives the NMT state machines: frames, timeouts, errors and NMT commands."""

    # generic (NMT_GT*) : automatic progress through the reset states
    INIT_DONE = auto()
    RESET_APPLICATION_DONE = auto()
    RESET_COMMUNICATION_DONE = auto()
    RESET_CONFIGURATION_DONE = auto()
    # CN (NMT_CT*)
    SOC_OR_SOA_RECEIVED = auto()  # a POWERLINK frame of the MN's cycle (SoC, SoA, PReq, PRes)
    SOC_RECEIVED = auto()
    BASIC_ETHERNET_TIMEOUT = auto()  # NMT_CNBasicEthernetTimeout_U32 (0x1F99) without frames
    DLL_ERROR = auto()  # a threshold counter reached its threshold (loss of SoC, PReq ...)
    # MN (NMT_MT*)
    BOOT_TIMEOUT = auto()  # no other MN heard in NOT_ACTIVE
    MANDATORY_CNS_IDENTIFIED = auto()
    MANDATORY_CNS_READY = auto()  # all mandatory CNs READY_TO_OPERATE
    START_OPERATION = auto()
    MANDATORY_CN_LOST = auto()
    # NMT state commands (received by a CN, or issued locally on the MN)
    CMD_START_NODE = auto()
    CMD_STOP_NODE = auto()
    CMD_ENTER_PRE_OPERATIONAL_2 = auto()
    CMD_ENABLE_READY_TO_OPERATE = auto()
    CMD_RESET_NODE = auto()
    CMD_RESET_COMMUNICATION = auto()
    CMD_RESET_CONFIGURATION = auto()
    CMD_SW_RESET = auto()


#: NMT command (plain or extended) -> the event it is for a CN
COMMAND_EVENTS: dict[int, NmtEvent] = {}
for _plain, _ev in (
    (NMTCommandId.NMT_START_NODE, NmtEvent.CMD_START_NODE),
    (NMTCommandId.NMT_STOP_NODE, NmtEvent.CMD_STOP_NODE),
    (NMTCommandId.NMT_ENTER_PRE_OPERATIONAL_2, NmtEvent.CMD_ENTER_PRE_OPERATIONAL_2),
    (NMTCommandId.NMT_ENABLE_READY_TO_OPERATE, NmtEvent.CMD_ENABLE_READY_TO_OPERATE),
    (NMTCommandId.NMT_RESET_NODE, NmtEvent.CMD_RESET_NODE),
    (NMTCommandId.NMT_RESET_COMMUNICATION, NmtEvent.CMD_RESET_COMMUNICATION),
    (NMTCommandId.NMT_RESET_CONFIGURATION, NmtEvent.CMD_RESET_CONFIGURATION),
    (NMTCommandId.NMT_SW_RESET, NmtEvent.CMD_SW_RESET),
):
    COMMAND_EVENTS[int(_plain)] = _ev
    COMMAND_EVENTS[int(_plain) + 0x20] = _ev  # the *Ex twin (0x41.. for 0x21..)


@dataclass(frozen=True, slots=True)
class Transition:
    """One state change, as published to listeners and logs."""

    old: NMTState
    new: NMTState
    event: NmtEvent
    transition_id: str  # DS 301 name, e.g. "NMT_CT4"


Table = dict[tuple[NMTState, NmtEvent], tuple[NMTState, str]]

_RESET_STATES = (S.NMT_GS_INITIALISING, S.NMT_GS_RESET_APPLICATION,
                 S.NMT_GS_RESET_COMMUNICATION, S.NMT_GS_RESET_CONFIGURATION)
_ACTIVE_CN = (S.NOT_ACTIVE, S.PRE_OPERATIONAL_1, S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE,
              S.OPERATIONAL, S.STOPPED, S.BASIC_ETHERNET)


def _generic(table: Table, active: tuple[NMTState, ...]) -> None:
    """The NMT_GT transitions both node kinds share (DS 301 §7.1.2)."""
    table[(S.NMT_GS_INITIALISING, NmtEvent.INIT_DONE)] = (S.NMT_GS_RESET_APPLICATION, "NMT_GT1")
    table[(S.NMT_GS_RESET_APPLICATION, NmtEvent.RESET_APPLICATION_DONE)] = (
        S.NMT_GS_RESET_COMMUNICATION, "NMT_GT10")
    table[(S.NMT_GS_RESET_COMMUNICATION, NmtEvent.RESET_COMMUNICATION_DONE)] = (
        S.NMT_GS_RESET_CONFIGURATION, "NMT_GT11")
    for st in active:
        table[(st, NmtEvent.CMD_SW_RESET)] = (S.NMT_GS_INITIALISING, "NMT_GT2")
        table[(st, NmtEvent.CMD_RESET_NODE)] = (S.NMT_GS_RESET_APPLICATION, "NMT_GT4")
        table[(st, NmtEvent.CMD_RESET_COMMUNICATION)] = (S.NMT_GS_RESET_COMMUNICATION, "NMT_GT5")
        table[(st, NmtEvent.CMD_RESET_CONFIGURATION)] = (S.NMT_GS_RESET_CONFIGURATION, "NMT_GT6")


def _cn_table() -> Table:
    t: Table = {}
    _generic(t, _ACTIVE_CN)
    t[(S.NMT_GS_RESET_CONFIGURATION, NmtEvent.RESET_CONFIGURATION_DONE)] = (S.NOT_ACTIVE, "NMT_CT1")
    t[(S.NOT_ACTIVE, NmtEvent.SOC_OR_SOA_RECEIVED)] = (S.PRE_OPERATIONAL_1, "NMT_CT2")
    t[(S.NOT_ACTIVE, NmtEvent.SOC_RECEIVED)] = (S.PRE_OPERATIONAL_1, "NMT_CT2")
    t[(S.NOT_ACTIVE, NmtEvent.BASIC_ETHERNET_TIMEOUT)] = (S.BASIC_ETHERNET, "NMT_CT3")
    t[(S.PRE_OPERATIONAL_1, NmtEvent.SOC_RECEIVED)] = (S.PRE_OPERATIONAL_2, "NMT_CT4")
    t[(S.PRE_OPERATIONAL_2, NmtEvent.CMD_ENABLE_READY_TO_OPERATE)] = (S.READY_TO_OPERATE, "NMT_CT5")
    t[(S.READY_TO_OPERATE, NmtEvent.CMD_START_NODE)] = (S.OPERATIONAL, "NMT_CT6")
    for st in (S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE, S.OPERATIONAL):
        t[(st, NmtEvent.CMD_STOP_NODE)] = (S.STOPPED, "NMT_CT7")
    for st in (S.READY_TO_OPERATE, S.OPERATIONAL):
        t[(st, NmtEvent.CMD_ENTER_PRE_OPERATIONAL_2)] = (S.PRE_OPERATIONAL_2, "NMT_CT8")
    t[(S.STOPPED, NmtEvent.CMD_ENTER_PRE_OPERATIONAL_2)] = (S.PRE_OPERATIONAL_2, "NMT_CT10")
    for st in (S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE, S.OPERATIONAL, S.STOPPED):
        t[(st, NmtEvent.DLL_ERROR)] = (S.PRE_OPERATIONAL_1, "NMT_CT11")
    t[(S.BASIC_ETHERNET, NmtEvent.SOC_OR_SOA_RECEIVED)] = (S.PRE_OPERATIONAL_1, "NMT_CT12")
    t[(S.BASIC_ETHERNET, NmtEvent.SOC_RECEIVED)] = (S.PRE_OPERATIONAL_1, "NMT_CT12")
    return t


def _mn_table() -> Table:
    t: Table = {}
    active = (S.NOT_ACTIVE, S.PRE_OPERATIONAL_1, S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE,
              S.OPERATIONAL, S.BASIC_ETHERNET)
    _generic(t, active)
    t[(S.NMT_GS_RESET_CONFIGURATION, NmtEvent.RESET_CONFIGURATION_DONE)] = (S.NOT_ACTIVE, "NMT_MT1")
    t[(S.NOT_ACTIVE, NmtEvent.BOOT_TIMEOUT)] = (S.PRE_OPERATIONAL_1, "NMT_MT2")
    t[(S.PRE_OPERATIONAL_1, NmtEvent.MANDATORY_CNS_IDENTIFIED)] = (S.PRE_OPERATIONAL_2, "NMT_MT3")
    t[(S.PRE_OPERATIONAL_2, NmtEvent.MANDATORY_CNS_READY)] = (S.READY_TO_OPERATE, "NMT_MT4")
    t[(S.READY_TO_OPERATE, NmtEvent.START_OPERATION)] = (S.OPERATIONAL, "NMT_MT5")
    for st in (S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE, S.OPERATIONAL):
        t[(st, NmtEvent.MANDATORY_CN_LOST)] = (S.PRE_OPERATIONAL_1, "NMT_MT6")
    return t


CN_TABLE: Table = _cn_table()
MN_TABLE: Table = _mn_table()

#: reset states left automatically, with the event that leaves each
_AUTO = {
    S.NMT_GS_INITIALISING: NmtEvent.INIT_DONE,
    S.NMT_GS_RESET_APPLICATION: NmtEvent.RESET_APPLICATION_DONE,
    S.NMT_GS_RESET_COMMUNICATION: NmtEvent.RESET_COMMUNICATION_DONE,
    S.NMT_GS_RESET_CONFIGURATION: NmtEvent.RESET_CONFIGURATION_DONE,
}

Listener = Callable[[Transition], None]


class NmtStateMachine:
    """A table-driven NMT state machine; events without a row are ignored (and counted)."""

    def __init__(self, table: Table, initial: NMTState = S.NMT_GS_INITIALISING) -> None:
        self._table = table
        self.state = initial
        self.listeners: list[Listener] = []
        self.ignored_events = 0
        #: set by the node while it is in a reset state, run by settle()
        self.reset_hooks: dict[NMTState, Callable[[], None]] = {}

    def handle(self, event: NmtEvent) -> Transition | None:
        row = self._table.get((self.state, event))
        if row is None:
            self.ignored_events += 1
            return None
        new, tid = row
        tr = Transition(self.state, new, event, tid)
        self.state = new
        for fn in self.listeners:
            fn(tr)
        return tr

    def settle(self) -> None:
        """Run through the reset states (NMT_GS_*) until a stable state is reached."""
        while self.state in _AUTO:
            hook = self.reset_hooks.get(self.state)
            if hook is not None:
                hook()
            self.handle(_AUTO[self.state])


def cn_state_machine() -> NmtStateMachine:
    return NmtStateMachine(CN_TABLE)


def mn_state_machine() -> NmtStateMachine:
    return NmtStateMachine(MN_TABLE)
