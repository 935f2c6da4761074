"""MnDevice.process_after: the application's step runs inside the cycle, right after one CN's
slot, so the PReqs that follow carry its result in the same cycle (the panel uses it for the
camera -> drive path)."""
from __future__ import annotations

import pytest

from epl.device import MnAppHooks
from tests.cn_drive_node.memseg import MemorySegment


@pytest.mark.timeout(30)
@pytest.mark.parametrize("after", [None, 2])
def test_the_step_runs_once_a_cycle_where_the_binding_says(after):
    seg = MemorySegment(drive=True, io=True)
    log: list[tuple] = []
    poll = seg.mn._poll_cn

    def logged_poll(view, rd):
        log.append(("slot", view.spec.node_id, seg.mn.counters.cycles))
        poll(view, rd)

    seg.mn._poll_cn = logged_poll
    panel_step = seg.binding.app.on_process_data

    def logged_step() -> None:
        log.append(("step", seg.mn.counters.cycles))
        panel_step()

    seg.binding.attach(MnAppHooks(on_process_data=logged_step, process_after=after))
    with seg:
        seg.wait(seg.operational, 15, "both CNs OPERATIONAL")
        mark = len(log)
        seg.wait(lambda: sum(e[0] == "step" for e in log[mark:]) >= 50, 10, "50 steps")
    run = log[mark:]
    steps = [i for i, e in enumerate(run) if e[0] == "step"]
    cycles = [run[i][1] for i in steps]
    assert len(set(cycles)) == len(cycles)  # once a cycle, never twice
    for i in steps[1:-1]:
        before, nxt = run[i - 1], run[i + 1]
        if after is None:  # after the cycle: the last slot (3) before it, a new cycle's after
            assert before[:2] == ("slot", 3) and nxt[:2] == ("slot", 2)
            assert nxt[2] == run[i][1] + 1
        else:  # between the drive's slot and the I/O node's, in the same cycle
            assert before[:2] == ("slot", 2) and nxt[:2] == ("slot", 3)
            assert before[2] == nxt[2] == run[i][1]
