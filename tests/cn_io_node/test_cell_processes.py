"""Real processes: plant + cn_drive + cn_io over POWERLINK/UDP (127.0.12.0) with an in-process
MN: the paper's paths run and move the ball; `eplcell button estop-robot press` stops both axes
and closes the valves; nothing moves again until release + reset."""
from __future__ import annotations

import time

import numpy as np
import pytest

from appliances.cn_io.paths import ValveSequencer
from appliances.cn_io import process_data as pd
from tests.cn_drive_node.cell import DriveCell
from tests.cn_drive_node.harness import sw_state
from appliances.common.cia402 import State

CYCLE_US = 2000  # the shared 2-core host cannot hold 1 ms for 4 Python processes + a test


@pytest.mark.timeout(240)
def test_paths_estop_and_restart_with_real_processes(tmp_path) -> None:
    with DriveCell(tmp_path, CYCLE_US) as cell:
        cell.start_running(timeout=90)
        p = cell.panel
        # each of the paper's three paths, chosen by RPDO, runs on cn_io and moves the ball
        moved = {}
        for path in (3, 2, 1):
            p.path, p.speed = path, 2
            seq = ValveSequencer(pd.PATH_NAMES[path], pd.SPEED_NAMES[2])
            allowed = {s.valves for s in seq.path.cycle[seq.speed]} | \
                {s.valves for s in seq.path.prelude[seq.speed]}
            time.sleep(0.5)
            t0 = len(cell.truth)
            time.sleep(3.0)
            rec = np.concatenate(cell.truth[t0:])
            seen = set(int(v) for v in rec["valves"]) - {0}
            assert seen and seen <= allowed, (path, seen, allowed)
            travel = np.hypot(np.diff(rec["ball_x_mm"]), np.diff(rec["ball_y_mm"])).sum()
            moved[path] = float(travel)
        # from the centre line_y moves the ball; a later path may find it where its jets do
        # not reach (the sequences are tuned from the centre, tests/plant/test_paths.py)
        assert moved[3] > 20.0 and sum(v > 20.0 for v in moved.values()) >= 2, moved
        # E-stop while the axes move and a valve is open
        r = cell.measure_estop()  # waits for > 0.2 rad/s before it presses
        # speed_at_press is a figure (it aligns the plant's press stamp, which lags on a busy
        # host, with the panel's samples), not asserted; what must hold: the stop and the valves
        print("estop figures:", r)
        assert r["zero_speed_at_mn"] is not None and r["valves_closed_in_plant"] is not None
        p.path = 0
        # pressed: the panel keeps asking for the enable sequence; refused (STO)
        time.sleep(1.0)
        s = p.samples[-1]
        assert s.relay == 0 and s.flags & 1 and sw_state(s.sw[0]) is State.SWITCH_ON_DISABLED
        assert s.vel == (0, 0)
        # released, no reset: still nothing moves
        cell.button("estop-robot", "release")
        time.sleep(1.0)
        s = p.samples[-1]
        assert s.relay == 1 and s.vel == (0, 0) and s.io_out == 0
        assert sw_state(s.sw[0]) is State.SWITCH_ON_DISABLED
        # reset (the button): the relay closes, the panel enables, the axes move again
        cell.button("reset", "press")
        cell.button("reset", "release")
        cell.wait(cell.running, 20, "running again after reset")
        cell.wait(lambda: max(abs(v) for v in p.samples[-1].vel) > 0.1e6, 10, "moving again")
