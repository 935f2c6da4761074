"""The MN's boot-up of its CNs never stalls (DS 301 §7.4, 0x1F89): under loss, delay and
duplication of frames, many times over, every CN ends OPERATIONAL; a lost NMT command (the
stuck CN of a 5 % loss run) costs a resend, a late SDO confirmation is not taken for the
current attempt. In-memory hub with fault injection; each run bounded, the end state asserted."""
from __future__ import annotations

import random
import time

import pytest

from epl.constants import MessageType, NMTCommandId, ServiceId
from epl.transport.memory import Fault, FaultAction, FaultContext
from tests.conformance.boot_cell import BootCell


def _nmt_command(cmd: NMTCommandId, dst: int):
    def match(ctx: FaultContext) -> bool:
        f = ctx.frame
        return (f[0] & 0x7F == MessageType.ASND and f[3] == ServiceId.NMT_COMMAND
                and f[4] == cmd and f[1] == dst and ctx.receiver == dst)
    return match


def _sdo_from(node: int):
    def match(ctx: FaultContext) -> bool:
        f = ctx.frame
        return f[0] & 0x7F == MessageType.ASND and f[3] == ServiceId.SDO and ctx.src == node
    return match


@pytest.mark.timeout(60)
@pytest.mark.parametrize("command", [NMTCommandId.NMT_ENABLE_READY_TO_OPERATE,
                                     NMTCommandId.NMT_START_NODE])
def test_a_lost_state_command_is_sent_again(command: NMTCommandId) -> None:
    """The stuck CN: its NMTEnableReadyToOperate (or NMTStartNode) lost once, it stayed in
    PRE_OPERATIONAL_2 (READY_TO_OPERATE) answering PReqs and the MN never asked again."""
    with BootCell() as cell:
        fault = cell.hub.add_fault(Fault(FaultAction.DROP, _nmt_command(command, 2), limit=1))
        assert cell.wait_operational(20), cell.describe()
        assert cell.hub.fault_uses(fault) == 1


@pytest.mark.timeout(60)
def test_a_late_sdo_confirmation_is_not_taken_for_the_next_attempt() -> None:
    """CN 2's SDO answers of its first configuration arrive after MNConfigurationTimeout: the
    MN resets it and configures it again; what comes late belongs to the dropped attempt."""
    with BootCell() as cell:
        window = time.monotonic() + 1.6  # every SDO answer of CN 2 until then comes 2 s late
        sdo = _sdo_from(2)
        late = cell.hub.add_fault(Fault(
            FaultAction.DELAY, lambda ctx: sdo(ctx) and time.monotonic() < window, delay_s=2.0))
        assert cell.wait_operational(30), cell.describe()
        rec = cell.mn.mn.boot.cn[2]
        assert cell.hub.fault_uses(late) >= 1
        assert rec.attempt >= 2  # the first configuration timed out or failed: reset, again
        assert cell.cns[2].od.get(0x1006) == 5000  # configured by the attempt that counted


@pytest.mark.timeout(60)
def test_a_lost_reset_is_sent_again() -> None:
    """CN 1 misses every PRes for a while (dropped by the DLL, NMTResetNode), and the reset
    itself is lost: the MN sees it answer from its old state and resets it again."""
    with BootCell() as cell:
        assert cell.wait_operational(20), cell.describe()
        lost = cell.hub.add_fault(Fault(FaultAction.DROP, _nmt_command(
            NMTCommandId.NMT_RESET_NODE, 1), limit=1))
        cell.mn.mn.boot.reset(cell.mn.mn.cns[1], "test")
        assert cell.wait_operational(20), cell.describe()
        assert cell.hub.fault_uses(lost) == 1
        assert cell.cns[1].cn.counters.resets >= 1


def _random(rate: float, seed: int):
    rng = random.Random(seed)
    return lambda ctx: rng.random() < rate


@pytest.mark.timeout(120)
@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("action", [FaultAction.DROP, FaultAction.DELAY, FaultAction.DUPLICATE])
def test_boot_ends_operational_under_faults(action: FaultAction, seed: int) -> None:
    """10 % of all frames lost, delayed (one to three cycles) or duplicated during the boot
    and for a while after it; once the fault ends every CN is OPERATIONAL."""
    with BootCell() as cell:
        fault = cell.hub.add_fault(Fault(action, _random(0.10, seed),
                                          delay_s=0.005 * (1 + seed % 3)))
        cell.wait_operational(4)
        cell.hub.remove_fault(fault)
        assert cell.wait_operational(30), cell.describe()
