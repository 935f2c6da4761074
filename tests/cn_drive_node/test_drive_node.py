"""The drive CN over an in-memory segment: CiA 402 over PDO, motion, lost PReq, STO."""
from __future__ import annotations

import math
import time

import pytest

from appliances.cn_drive import process_data as pd
from appliances.common.cia402 import State
from appliances.cn_drive.drive import DriveConfig
from appliances.cn_drive.process_data import UNITS_PER_RAD, from_units
from epl.transport.memory import Fault, FaultAction, MemoryHub
from tests.cn_drive_node.harness import sw_state
from tests.cn_drive_node.memseg import MemorySegment

pytestmark = pytest.mark.timeout(40)
HOME = DriveConfig().home_offset_rad
V_MAX = DriveConfig().axes[0].v_max


def _enabled(seg: MemorySegment) -> bool:
    return seg.panel._t_motion is not None


def test_layout_sizes_and_names() -> None:
    from epl.pdo import RxPdo, TxPdo

    od = pd.object_dictionary()
    assert RxPdo(od, 0).size == 22 and TxPdo(od, 0).size == 43
    assert pd.LAYOUT.var("SensorStamp_U64").data_type.name == "UNSIGNED64"
    with pytest.raises(KeyError, match="known"):
        pd.LAYOUT.var("Nope_U8")


def test_enable_sequence_and_homing_over_pdo() -> None:
    with MemorySegment(io=False) as seg:
        seg.wire.feed(True)
        seg.wait(seg.operational, 15, "CN 2 OPERATIONAL")
        seg.wait(lambda: (seg.wire.feed(True), _enabled(seg))[1], 10, "enabled and homed")
        seen = {sw_state(s.sw[0]) for s in seg.panel.samples}
        # the standard's path 2, 3, 4 was walked, then homing on the current position (37)
        assert {State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON, State.SWITCHED_ON,
                State.OPERATION_ENABLED} <= seen
        drv = seg.drive.drive
        assert all(a.homed for a in drv.axes)
        for ax in (0, 1):
            assert abs(from_units(seg.panel.d.position(ax)) - HOME[ax]) < 1e-5
        transitions = [e.transition for e in drv.events if e.axis == 0]
        assert transitions[:4] == [1, 2, 3, 4]
        # the echoed stamp is one the panel sent (it sends now_ns() every cycle)
        assert 0 < time.time_ns() - seg.panel.d.stamp_echo < 1e9


def test_target_step_moves_within_limits_and_lands() -> None:
    with MemorySegment(io=False) as seg:
        seg.wire.feed(True)
        seg.wait(lambda: (seg.wire.feed(True), _enabled(seg))[1], 20, "enabled")
        step = 0.5  # rad
        seg.panel.motion = lambda t: (step, -step)
        n0 = len(seg.panel.samples)

        def landed() -> bool:
            seg.wire.feed(True)
            s = seg.panel.samples[-1]
            target = [seg.panel.base[0] + round(step * UNITS_PER_RAD),
                      seg.panel.base[1] - round(step * UNITS_PER_RAD)]
            return all(abs(s.pos[a] - target[a]) < 200 and s.sw[a] & 0x0400 for a in (0, 1))
        seg.wait(landed, 10, "target reached (bit 10) on both axes")
        run = list(seg.panel.samples)[n0:]
        for a, sign in ((0, 1), (1, -1)):
            v = [s.vel[a] / UNITS_PER_RAD for s in run]
            assert max(abs(x) for x in v) <= V_MAX * 1.001
            assert max(abs(x) for x in v) > 1.0  # it really moved
            p = [sign * (s.pos[a] - seg.panel.base[a]) / UNITS_PER_RAD for s in run]
            assert max(p) <= step + 1e-3  # no overshoot beyond the target window
            fe = [abs(s.ferr[a]) / UNITS_PER_RAD for s in run]
            assert max(fe) < DriveConfig().axes[0].following_error_window
            assert all(sw_state(s.sw[a]) is State.OPERATION_ENABLED for s in run)
        # the plant got the physical angles while moving
        assert len(seg.angles) > 0.08e6 / seg.cycle_us  # every cycle of the ~0.1 s move
        t, m1, m2, stamp = seg.angles[-1]
        assert math.isclose(m1, HOME[0] + step, abs_tol=1e-3)
        assert math.isclose(m2, HOME[1] - step, abs_tol=1e-3)


def test_lost_preq_brakes_to_a_stop() -> None:
    hub = MemoryHub()
    with MemorySegment(io=False, hub=hub) as seg:
        seg.wait(lambda: (seg.wire.feed(True), _enabled(seg))[1], 20, "enabled")
        seg.panel.motion = lambda t: (3.0 * t, 3.0 * t)  # a ramp: the axes keep moving
        seg.wait(lambda: (seg.wire.feed(True),
                          abs(seg.drive.drive.axes[0].axis.v_act) > 2.5)[1], 5, "moving")
        # every frame from the MN to the drive is lost (cable cut at the drive)
        hub.add_fault(Fault(FaultAction.DROP, lambda c: c.receiver == 2))
        drv = seg.drive.drive
        seg.wait(lambda: (seg.wire.feed(True), drv.commands_timed_out and all(
            a.axis.v_act == 0.0 for a in drv.axes))[1], 5, "timed out, axes at rest")
        assert seg.drive.stats.enable_lost_cause == "command timeout"
        causes = [(e.new, e.cause) for e in drv.events if e.axis == 0]
        assert (State.QUICK_STOP_ACTIVE, "command timeout") in causes
        assert seg.drive.stats.timer_steps > 0  # the drive's own timer noticed the silence
        assert all(a.state is State.SWITCH_ON_DISABLED for a in drv.axes)  # option 2
        # braked at the quick-stop ramp (300 rad/s²) from ~3 rad/s: well under 0.1 s of motion
        assert seg.drive.stats.stopped_ns - seg.drive.stats.enable_lost_ns < 0.1e9 + 5 * seg.cycle_us * 1e3


def test_cn_leaving_operational_stops_the_axes() -> None:
    from epl.constants import NMTCommandId, NMTState

    with MemorySegment(io=False) as seg:
        seg.wait(lambda: (seg.wire.feed(True), _enabled(seg))[1], 20, "enabled")
        seg.panel.motion = lambda t: (2.0 * t, 2.0 * t)
        seg.wait(lambda: (seg.wire.feed(True),
                          abs(seg.drive.drive.axes[0].axis.v_act) > 1.5)[1], 5, "moving")
        drv = seg.drive.drive
        timeouts0, missed0 = drv.counters.command_timeouts, seg.drive.stats.soc_missed_steps
        left = []
        seg.cns[2].nmt.listeners.append(lambda tr: left.append(tr.new))
        seg.mn.send_nmt_command(2, NMTCommandId.NMT_STOP_NODE)
        seg.wait(lambda: (seg.wire.feed(True), drv.counters.command_timeouts > timeouts0)[1], 5,
                 "command timeout")
        assert NMTState.STOPPED in left
        # SoCs kept coming with PReqs but no RPDO: the SoC rule counted the missed commands
        assert seg.drive.stats.soc_missed_steps > missed0
        seg.wait(lambda: (seg.wire.feed(True), all(a.axis.v_act == 0.0 for a in drv.axes))[1],
                 5, "axes at rest")


def test_sto_takes_torque_off_in_the_cycle_it_is_seen() -> None:
    with MemorySegment(io=False) as seg:
        seg.wait(lambda: (seg.wire.feed(True), _enabled(seg))[1], 20, "enabled")
        seg.panel.motion = lambda t: (2.0 * t, -2.0 * t)
        seg.wait(lambda: (seg.wire.feed(True),
                          abs(seg.drive.drive.axes[0].axis.v_act) > 1.5)[1], 5, "moving")
        n0 = len(seg.panel.samples)
        seg.wire.feed(False)  # the relay opened
        seg.wait(lambda: any(s.flags & pd.FLAG_STO for s in list(seg.panel.samples)[n0:]), 2,
                 "STO in a PRes")
        time.sleep(0.1)
        run = list(seg.panel.samples)[n0 - 1:]
        first = next(i for i, s in enumerate(run) if s.flags & pd.FLAG_STO)
        before, at = run[first - 1], run[first]
        for a in (0, 1):
            assert sw_state(before.sw[a]) is State.OPERATION_ENABLED
            # the very PRes that shows STO shows the power stage off and bit 14
            assert sw_state(at.sw[a]) is State.SWITCH_ON_DISABLED and at.sw[a] & 0x4000
            v = [abs(x.vel[a]) for x in run[first:]]
            assert all(b <= a_ for a_, b in zip(v, v[1:]))  # coasting, never driven again
            assert v[-1] < v[0]
        # the panel keeps asking for the enable sequence: refused while STO is active
        assert all(sw_state(s.sw[a]) is State.SWITCH_ON_DISABLED
                   for s in run[first:] for a in (0, 1))
        stats = seg.drive.stats
        assert stats.enable_lost_cause == "STO" and stats.enable_lost_ns == stats.sto_ns


def test_a_silent_sto_wire_is_sto() -> None:
    with MemorySegment(io=False) as seg:
        seg.wait(lambda: (seg.wire.feed(True), _enabled(seg))[1], 20, "enabled")
        # nobody feeds the wire now: after StoWireTimeoutMs (100 ms) it reads as STO
        seg.wait(lambda: seg.panel.samples[-1].flags & pd.FLAG_STO_WIRE_STALE, 2, "stale")
        s = seg.panel.samples[-1]
        assert s.flags & pd.FLAG_STO and sw_state(s.sw[0]) is State.SWITCH_ON_DISABLED
