"""NMT tables and threshold counters (DS 301 §7.1, §4.7.4), and a boot over the in-memory hub."""
from __future__ import annotations

import threading
import time

import pytest

from epl.dll.cn import CnConfig, ControlledNode
from epl.constants import NMTState as S
from epl.dll.mn import CnBoot, CnSpec, ManagingNode, MnConfig
from epl.dll.errors import ThresholdCounter
from epl.nmt import CN_TABLE, MN_TABLE, NmtEvent as E, cn_state_machine
from epl.transport.memory import MemoryHub

CN_PATH = [
    (E.SOC_OR_SOA_RECEIVED, S.PRE_OPERATIONAL_1, "NMT_CT2"),
    (E.SOC_RECEIVED, S.PRE_OPERATIONAL_2, "NMT_CT4"),
    (E.CMD_ENABLE_READY_TO_OPERATE, S.READY_TO_OPERATE, "NMT_CT5"),
    (E.CMD_START_NODE, S.OPERATIONAL, "NMT_CT6"),
    (E.CMD_STOP_NODE, S.STOPPED, "NMT_CT7"),
    (E.CMD_ENTER_PRE_OPERATIONAL_2, S.PRE_OPERATIONAL_2, "NMT_CT10"),
    (E.DLL_ERROR, S.PRE_OPERATIONAL_1, "NMT_CT11"),
]


def test_cn_boots_through_the_standard_path() -> None:
    sm = cn_state_machine()
    seen = []
    sm.listeners.append(seen.append)
    sm.settle()
    assert sm.state == S.NOT_ACTIVE
    for event, state, tid in CN_PATH:
        tr = sm.handle(event)
        assert tr is not None and (tr.new, tr.transition_id) == (state, tid)
    assert [t.new for t in seen][:4] == [S.NMT_GS_RESET_APPLICATION, S.NMT_GS_RESET_COMMUNICATION,
                                         S.NMT_GS_RESET_CONFIGURATION, S.NOT_ACTIVE]


@pytest.mark.parametrize("state", [S.PRE_OPERATIONAL_1, S.PRE_OPERATIONAL_2, S.OPERATIONAL])
def test_illegal_commands_are_ignored_and_counted(state: S) -> None:
    sm = cn_state_machine()
    sm.state = state
    before = sm.ignored_events
    # StartNode is only legal in READY_TO_OPERATE
    assert sm.handle(E.CMD_START_NODE) is None or state == S.READY_TO_OPERATE
    assert sm.state == state and sm.ignored_events == before + 1


@pytest.mark.parametrize("table", [CN_TABLE, MN_TABLE])
def test_every_active_state_resets_on_reset_commands(table) -> None:
    for st in (S.PRE_OPERATIONAL_1, S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE, S.OPERATIONAL):
        assert table[(st, E.CMD_RESET_NODE)][0] == S.NMT_GS_RESET_APPLICATION
        assert table[(st, E.CMD_RESET_COMMUNICATION)][0] == S.NMT_GS_RESET_COMMUNICATION


def test_threshold_counter_plus_eight_minus_one() -> None:
    c = ThresholdCounter(threshold=15)
    assert not c.error()  # 8
    for _ in range(8):
        c.good()
    assert c.count == 0
    assert not c.error() and c.error()  # 8, then 16 >= 15: signalled, restarts at 0
    assert (c.count, c.cumulative, c.signalled) == (0, 3, 1)


@pytest.mark.timeout(30)
def test_mn_boots_three_cns_over_the_memory_hub() -> None:
    hub = MemoryHub()
    cns = [ControlledNode(hub.attach(n), CnConfig(n, cycle_us=5000)) for n in (1, 2, 3)]
    mn = ManagingNode(hub.attach(240), [CnSpec(n, pres_timeout_us=3000) for n in (1, 2, 3)],
                      MnConfig(cycle_us=5000, boot_listen_ms=5))
    stop = threading.Event()
    threads = [threading.Thread(target=c.run, args=(stop.is_set, 0.005), daemon=True)
               for c in cns]
    threads.append(threading.Thread(target=mn.run, args=(stop.is_set,), daemon=True))
    for t in threads:
        t.start()
    try:
        end = time.monotonic() + 20
        while time.monotonic() < end and not (
                mn.state == S.OPERATIONAL and all(c.state == S.OPERATIONAL for c in cns)):
            time.sleep(0.02)
    finally:
        stop.set()
        for t in threads:
            t.join(5)
    assert mn.state == S.OPERATIONAL
    assert [c.state for c in cns] == [S.OPERATIONAL] * 3
    assert all(v.boot == CnBoot.OPERATIONAL for v in mn.cns.values())
    assert all(c.counters.pres_sent > 0 for c in cns)


@pytest.mark.timeout(40)
def test_an_operational_cn_that_falls_back_is_led_through_boot_step2_again() -> None:
    """The MN watches an OPERATIONAL CN only when its reported state changes (BootUp.reported):
    a CN sent to PRE_OPERATIONAL_2 must still be noticed, enabled and started again, without a
    reset, and a steady segment leaves nothing for the boot-up to visit each cycle."""
    from epl.constants import NMTCommandId
    from epl.dll.mn import MnHooks

    hub = MemoryHub()
    cns = [ControlledNode(hub.attach(n), CnConfig(n, cycle_us=5000)) for n in (1, 2, 3)]
    events: list[tuple[int, str]] = []
    mn = ManagingNode(hub.attach(240), [CnSpec(n, pres_timeout_us=3000) for n in (1, 2, 3)],
                      MnConfig(cycle_us=5000, boot_listen_ms=5),
                      hooks=MnHooks(on_cn_event=(lambda n, what: events.append((n, what)),)))
    stop = threading.Event()
    threads = [threading.Thread(target=c.run, args=(stop.is_set, 0.005), daemon=True)
               for c in cns]
    threads.append(threading.Thread(target=mn.run, args=(stop.is_set,), daemon=True))

    def all_operational() -> bool:
        return mn.state == S.OPERATIONAL and all(c.state == S.OPERATIONAL for c in cns) and all(
            v.boot == CnBoot.OPERATIONAL and v.state == S.OPERATIONAL for v in mn.cns.values())

    def wait(cond, seconds: float) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end and not cond():
            time.sleep(0.005)
        return cond()

    for t in threads:
        t.start()
    try:
        assert wait(all_operational, 20), [c.state for c in cns]
        assert not mn.boot.stepping  # nothing waits: the boot-up's step visits no CN
        seen: list[S] = []
        cns[1].nmt.listeners.append(lambda tr: seen.append(tr.new))
        mn.send_nmt_command(2, NMTCommandId.NMT_ENTER_PRE_OPERATIONAL_2)
        assert wait(lambda: events.count((2, "operational")) == 2 and all_operational(), 10), (
            events, cns[1].state, mn.boot.cn[2])
    finally:
        stop.set()
        for t in threads:
            t.join(5)
    assert seen[:3] == [S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE, S.OPERATIONAL]
    assert mn.boot.cn[2].resets == 0 and mn.boot.cn[2].attempt == 1  # led, not reset
    assert [events.count((n, "operational")) for n in (1, 3)] == [1, 1]
