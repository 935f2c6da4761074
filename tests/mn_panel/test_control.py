"""The control loop: mirrored camera values -> drive targets, holding on stale data and on
points the IK refuses (which must never reach the drive's PReq)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from appliances.common.cia402 import State
from appliances.cn_drive.process_data import UNITS_PER_RAD
from appliances.common.geometry import BALL_RADIUS_MM, EVENT_CAMERA, TABLE_X_MM, TABLE_Y_MM
from appliances.mn_panel.calibration import PixelToTable
from appliances.mn_panel.control import RESET_PULSE_CYCLES, camera_px_per_unit, onto_table
from appliances.mn_panel.kinematics import Kinematics
from appliances.mn_panel.modbus_server import VisionFix
from appliances.common.modbus_map import BlobStatus
from appliances.mn_panel.objects import Motion, PanelError, Source, cmd_key, status_key
from epl.pdo import TxPdo
from tests.mn_panel.conftest import DriveBehindMirror, run

KIN = Kinematics()


def ready(panel, clock, motion: Motion = Motion.PROFILE, **drive) -> tuple:
    """The loop with the real drive model enabled and homed behind the mirror; in profile
    position the drive's target is each sample's IK, what the selection tests look at (the
    set-point generator of cyclic mode has tests of its own, below and in test_motion.py)."""
    loop, od, peers = panel
    od.set(*cmd_key("MotionMode_U8"), int(motion))
    drive = DriveBehindMirror(loop, **drive)
    run(loop, drive, clock, 30)
    assert all(a.ready for a in loop.axes), [a.state for a in loop.axes]
    return loop, od, peers, drive


def put_ball(loop, peers, clock, u: float, v: float, age_ns: int = 2_000_000) -> tuple[int, int]:
    """Write a tracker result into the camera's TPDO mirror (as its PRes would)."""
    scale = camera_px_per_unit(peers["cn_camera"])
    k = loop.cam
    raw = (round(u / scale), round(v / scale))
    loop.values[k["x"]], loop.values[k["y"]] = raw
    loop.values[k["stamp"]] = clock.t - age_ns
    if k["valid"] is not None:
        loop.values[k["valid"]] = 1
    return raw


def drive_targets(loop) -> tuple[int, int]:
    return loop.values[loop.drv["target1"]], loop.values[loop.drv["target2"]]


def drive_preq(od, peers) -> bytes:
    """The payload of the drive's next PReq, packed by the MN's own TPDO channel."""
    return TxPdo(od, peers["cn_drive"].channel).pack()


def test_enable_sequence_and_homing_with_the_real_drive_model(panel, clock) -> None:
    loop, od, peers, drive = ready(panel, clock)
    for i, ax in enumerate(drive.drive.axes):
        ts = [e.transition for e in drive.drive.events if e.axis == i]
        assert ts[:4] == [1, 2, 3, 4]  # init, Shutdown, Switch on, Enable operation
        assert ax.homed and ax.state is State.OPERATION_ENABLED
    # homed on the parked pose: the bus position is the physical arm angle
    for i in range(2):
        assert loop.values[loop.drv[f"pos{i + 1}"]] == round(
            drive.drive.axes[i].axis.p_act * UNITS_PER_RAD)
    assert loop.values[status_key("DriveHomed_U8")] == 0b11


@settings(max_examples=300, deadline=None)
@given(ex=st.floats(-60.0, 460.0), ey=st.floats(-60.0, 360.0),
       tx=st.floats(BALL_RADIUS_MM, TABLE_X_MM - BALL_RADIUS_MM),
       ty=st.floats(BALL_RADIUS_MM, TABLE_Y_MM - BALL_RADIUS_MM))
def test_an_estimate_just_off_the_table_is_brought_onto_it_and_never_farther_from_the_ball(
        ex, ey, tx, ty) -> None:
    x, y = onto_table(ex, ey)
    r = BALL_RADIUS_MM
    inside = r <= ex <= TABLE_X_MM - r and r <= ey <= TABLE_Y_MM - r
    if inside:
        assert (x, y) == (ex, ey)
    moved = math.hypot(x - ex, y - ey)
    assert moved <= r + 1e-9  # at most one radius: farther out it is left alone
    if moved:
        assert r <= x <= TABLE_X_MM - r and r <= y <= TABLE_Y_MM - r
    # wherever the ball truly is, the result is no farther from it than the estimate
    assert math.hypot(x - tx, y - ty) <= math.hypot(ex - tx, ey - ty) + 1e-9


def test_an_estimate_far_off_the_table_is_left_for_the_workspace_check() -> None:
    assert onto_table(-100.0, 150.0) == (-100.0, 150.0)
    assert onto_table(385.0, 10.0) == (380.0, 20.0)  # 11 mm off: the corner's centre


# the fixture is shared by the examples on purpose: the loop must keep following new samples
@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(x=st.floats(0.0, 400.0), y=st.floats(0.0, 300.0))
def test_targets_forward_kinematics_back_to_the_ball_within_1um(panel, clock, x, y) -> None:
    loop, od, peers = panel
    od.set(*cmd_key("MotionMode_U8"), int(Motion.PROFILE))  # the target: each sample's IK
    loop.axes[0].homed = loop.axes[1].homed = True  # as if enabled and homed
    for i, k in ((0, "sw1"), (1, "sw2")):
        loop.values[loop.drv[k]] = 0x0027  # OPERATION_ENABLED
    u, v = (float(a) for a in EVENT_CAMERA.table_to_pixel(x, y, BALL_RADIUS_MM))
    clock.t += 1_000_000
    raw = put_ball(loop, peers, clock, u, v)
    loop.step()
    s = camera_px_per_unit(peers["cn_camera"])
    # the ball where the camera model (numpy, geometry.py) puts the transmitted pixel, brought
    # onto where a ball's centre can be (one radius inside the walls)
    bx, by = onto_table(*(float(a) for a in EVENT_CAMERA.pixel_to_table(raw[0] * s, raw[1] * s,
                                                                         BALL_RADIUS_MM)))
    t1, t2 = drive_targets(loop)
    fx, fy = KIN.forward(t1 / UNITS_PER_RAD, t2 / UNITS_PER_RAD)
    assert math.hypot(fx - bx, fy - by) < 1e-3, (x, y, fx - bx, fy - by)
    assert loop.values[loop.drv["stamp"]] == loop.values[loop.cam["stamp"]]
    assert loop.values[status_key("LastError_U8")] == PanelError.NONE


def test_pixel_map_matches_the_camera_model_over_the_sensor() -> None:
    p2t = PixelToTable.for_camera()
    u, v = np.meshgrid(np.linspace(0, 127, 17), np.linspace(0, 127, 17))
    xs, ys = EVENT_CAMERA.pixel_to_table(u, v, BALL_RADIUS_MM)
    got = np.array([p2t(a, b) for a, b in zip(u.ravel(), v.ravel())])
    assert np.abs(got[:, 0] - xs.ravel()).max() < 1e-9
    assert np.abs(got[:, 1] - ys.ravel()).max() < 1e-9


def test_stale_event_data_holds_the_last_target_and_reports(panel, clock) -> None:
    loop, od, peers, drive = ready(panel, clock)
    u, v = EVENT_CAMERA.table_to_pixel(150.0, 200.0, BALL_RADIUS_MM)
    put_ball(loop, peers, clock, float(u), float(v))
    run(loop, drive, clock, 1)
    good, stamp = drive_targets(loop), loop.values[loop.drv["stamp"]]
    # the camera then reports another position, but its stamp is older than MaxAgeEvent
    u2, v2 = EVENT_CAMERA.table_to_pixel(300.0, 60.0, BALL_RADIUS_MM)
    max_age_ns = loop.values[cmd_key("MaxAgeEvent_U32")] * 1000
    put_ball(loop, peers, clock, float(u2), float(v2), age_ns=max_age_ns + 1_000_000)
    run(loop, drive, clock, 5)
    assert drive_targets(loop) == good
    assert loop.values[loop.drv["stamp"]] == stamp
    assert loop.values[status_key("LastError_U8")] == PanelError.STALE
    assert loop.values[status_key("StaleCycles_U32")] == 5
    # fresh again: followed
    put_ball(loop, peers, clock, float(u2), float(v2))
    run(loop, drive, clock, 1)
    assert drive_targets(loop) != good
    assert loop.counters.samples_used == 2


def test_point_outside_the_workspace_is_held_reported_and_never_sent(panel, clock) -> None:
    loop, od, peers, drive = ready(panel, clock)
    p2t = PixelToTable.for_camera()
    # pixels the camera sees whose table point the robot cannot reach (near edge, off-table)
    outside = []
    for u in range(0, 128, 4):
        for v in range(0, 128, 4):
            try:
                KIN.inverse(*p2t(u, v))
            except ValueError:
                outside.append((u, v))
    assert outside, "the camera sees no unreachable point?"
    u, v = EVENT_CAMERA.table_to_pixel(200.0, 150.0, BALL_RADIUS_MM)
    put_ball(loop, peers, clock, float(u), float(v))
    run(loop, drive, clock, 1)
    good = drive_targets(loop)
    before = drive_preq(od, peers)
    sent = {before}
    for n, (u, v) in enumerate(outside[:20], 1):
        put_ball(loop, peers, clock, u, v)
        run(loop, drive, clock, 1)
        sent.add(drive_preq(od, peers))
        assert drive_targets(loop) == good
        assert loop.values[status_key("OutOfWorkspace_U32")] == n
    assert loop.values[status_key("LastError_U8")] == PanelError.OUT_OF_WORKSPACE
    assert "mm from motor" in loop.last_error_text or "motors" in loop.last_error_text
    assert sent == {before}  # not one PReq payload changed
    # the drive itself never got a target other than the good one
    for ax, g in zip(drive.drive.axes, good):
        assert abs(ax.axis.p_set + ax.enc_offset - g / UNITS_PER_RAD) < 1e-9


def test_manual_outside_workspace_refused_and_home_source(panel, clock) -> None:
    loop, od, peers, drive = ready(panel, clock)
    od.set(*cmd_key("Source_U8"), int(Source.MANUAL))
    od.set(*cmd_key("ManualX_I32"), 120_000)
    od.set(*cmd_key("ManualY_I32"), 80_000)
    run(loop, drive, clock, 1)
    t_manual = drive_targets(loop)
    assert KIN.forward(*(t / UNITS_PER_RAD for t in t_manual)) == pytest.approx((120, 80),
                                                                                abs=1e-3)
    od.set(*cmd_key("ManualY_I32"), 2_000_000)  # 2 m away
    run(loop, drive, clock, 3)
    assert drive_targets(loop) == t_manual
    assert loop.counters.out_of_workspace == 1  # one new target, refused once
    od.set(*cmd_key("Source_U8"), int(Source.HOME))
    run(loop, drive, clock, 1)
    assert KIN.forward(*(t / UNITS_PER_RAD for t in drive_targets(loop))) == pytest.approx(
        (200, 150), abs=1e-3)
    assert loop.values[status_key("ActiveSource_U8")] == Source.HOME


def test_frame_source_uses_ok_results_only_and_checks_their_age(panel, clock) -> None:
    loop, od, peers, drive = ready(panel, clock)
    fixes: list = [None]
    loop.frame_source = lambda: fixes[0]
    od.set(*cmd_key("Source_U8"), int(Source.FRAME))
    run(loop, drive, clock, 2)
    assert loop.values[status_key("LastError_U8")] == PanelError.NO_DATA
    fixes[0] = VisionFix(250.0, 100.0, clock.t - 20_000_000, BlobStatus.OK, clock.t - 1_000_000)
    run(loop, drive, clock, 1)
    t = drive_targets(loop)
    assert KIN.forward(*(a / UNITS_PER_RAD for a in t)) == pytest.approx((250, 100), abs=1e-3)
    assert loop.values[loop.drv["stamp"]] == fixes[0].frame_ts_ns
    fixes[0] = VisionFix(50.0, 50.0, clock.t, BlobStatus.SEVERAL_BLOBS, clock.t)
    run(loop, drive, clock, 1)
    assert drive_targets(loop) == t and loop.last_error == PanelError.NO_DATA
    fixes[0] = VisionFix(50.0, 50.0, clock.t - 200_000_000, BlobStatus.OK, clock.t)
    run(loop, drive, clock, 1)
    assert drive_targets(loop) == t and loop.last_error == PanelError.STALE
    fixes[0] = None  # the server says stale (no result for its stale time)
    run(loop, drive, clock, 1)
    assert drive_targets(loop) == t and loop.last_error == PanelError.STALE


def test_latency_is_recorded_when_the_preq_leaves(panel, clock) -> None:
    loop, od, peers, drive = ready(panel, clock)
    loop.latency.clock = clock
    loop.event_arrival_ns = lambda: clock.t - 300_000
    u, v = EVENT_CAMERA.table_to_pixel(100.0, 100.0, BALL_RADIUS_MM)
    put_ball(loop, peers, clock, float(u), float(v), age_ns=2_000_000)
    loop.step()
    clock.t += 700_000  # the next SoC, then the drive's PReq
    loop.latency.sent()
    loop.latency.sent()  # a second PReq without a new sample records nothing
    n, s, a = loop.latency.arrays()
    assert n == 1 and s.tolist() == [2_700_000] and a.tolist() == [1_000_000]


def test_io_gets_path_speed_light_and_a_reset_pulse(panel, clock) -> None:
    loop, od, peers, drive = ready(panel, clock)
    io = loop.io
    od.set(*cmd_key("Path_U8"), 3)
    od.set(*cmd_key("Speed_U8"), 2)
    od.set(*cmd_key("Light_U8"), 0)
    loop.values[io["inputs"]] = 0x0B
    if io["safety"] is not None:
        loop.values[io["safety"]] = 2
    od.set(*cmd_key("ResetAck_U8"), 1)
    pulse = []
    for _ in range(RESET_PULSE_CYCLES + 5):
        run(loop, drive, clock, 1)
        pulse.append(loop.values[io["reset_ack"]])
    assert pulse == [1] * RESET_PULSE_CYCLES + [0] * 5
    assert od.get(*cmd_key("ResetAck_U8")) == 0
    assert (loop.values[io["path"]], loop.values[io["speed"]]) == (3, 2)
    assert loop.values[io["light"]] == 0
    assert loop.values[status_key("Inputs_U8")] == 0x0B


def test_drive_fault_is_reset_and_the_axis_enabled_again(panel, clock) -> None:
    loop, od, peers, drive = ready(panel, clock)
    drive.blocked = (True, False)
    od.set(*cmd_key("Source_U8"), int(Source.MANUAL))
    od.set(*cmd_key("ManualX_I32"), 60_000)
    od.set(*cmd_key("ManualY_I32"), 250_000)
    states = []
    for _ in range(400):
        run(loop, drive, clock, 1)
        states.append(drive.drive.axes[0].state)
        if State.FAULT in states:
            drive.blocked = (False, False)
    assert State.FAULT in states
    assert loop.axes[0].fault_resets >= 1
    assert drive.drive.axes[0].state is State.OPERATION_ENABLED and loop.axes[0].ready
    ts = [e.transition for e in drive.drive.events if e.axis == 0]
    assert 15 in ts  # the fault reset transition


def _rolling_ball_error(panel, clock, motion: Motion) -> tuple[float, int]:
    """The arm's TCP against a ball rolling at 300 mm/s across the table, with the real drive
    model behind the mirror: (worst error in mm once under way, the drive's modes display)."""
    loop, od, peers, drive = ready(panel, clock, motion)
    x0, y0, speed = 120.0, 170.0, 300.0
    worst = 0.0
    for n in range(600):
        x = x0 + speed * n * 1e-3
        u, v = EVENT_CAMERA.table_to_pixel(x, y0, BALL_RADIUS_MM)
        raw = put_ball(loop, peers, clock, float(u), float(v), age_ns=0)
        run(loop, drive, clock, 1)
        if n >= 300:
            s = camera_px_per_unit(peers["cn_camera"])
            bx, by = (float(a) for a in EVENT_CAMERA.pixel_to_table(raw[0] * s, raw[1] * s,
                                                                    BALL_RADIUS_MM))
            fx, fy = KIN.forward(*(a.axis.p_act for a in drive.drive.axes))
            worst = max(worst, math.hypot(fx - bx, fy - by))
    return worst, loop.values[loop.drv["display1"]]


def test_cyclic_motion_keeps_the_arm_on_a_rolling_ball_profile_position_behind_it(
        clock) -> None:
    """MotionMode_U8 = CYCLIC (the default): after homing the drive runs in cyclic synchronous
    position and the arm stays on the ball; in profile position every target is braked for,
    and the arm trails the ball by the braking distance."""
    from tests.mn_panel.conftest import make_panel

    cyclic, mode_c = _rolling_ball_error(make_panel(clock), clock, Motion.CYCLIC)
    profile, mode_p = _rolling_ball_error(make_panel(clock), clock, Motion.PROFILE)
    assert (mode_c, mode_p) == (8, 1)
    assert cyclic < 1.5, cyclic  # the pixel fixed point and the loop's own lag
    assert profile > 2 * cyclic, (profile, cyclic)


def test_switching_the_motion_mode_while_running_never_jumps(panel, clock) -> None:
    loop, od, peers, drive = ready(panel, clock, Motion.CYCLIC)
    u, v = EVENT_CAMERA.table_to_pixel(250.0, 120.0, BALL_RADIUS_MM)
    put_ball(loop, peers, clock, float(u), float(v))
    run(loop, drive, clock, 400)  # there, at rest
    for motion in (Motion.PROFILE, Motion.CYCLIC, Motion.PROFILE, Motion.CYCLIC):
        od.set(*cmd_key("MotionMode_U8"), int(motion))
        for _ in range(20):
            run(loop, drive, clock, 1)
            for i in (1, 2):  # every target within 0.1 mrad of where the axis is
                assert abs(loop.values[loop.drv[f"target{i}"]]
                           - loop.values[loop.drv[f"pos{i}"]]) < 100
        assert loop.values[loop.drv["display1"]] == (8 if motion is Motion.CYCLIC else 1)


@pytest.mark.parametrize("who", ["mn", "drive", "jitter"])
def test_stalls_and_jitter_do_not_trip_the_drive_in_cyclic_mode(panel, clock, who) -> None:
    """While the ball rolls and bounces, now and then the MN stalls for 6 cycles (no PReq: the
    drive carries its set positions on) or the drive for 30 (then one step over the whole
    gap), or the drive's PReqs come 0.3 and 1.7 ms apart by turns (a loaded host): the drive
    neither trips its following error nor times out. (The MN's stall in one step, and the
    jitter landed on every set position, each tripped it: 2 and 23 faults.)"""
    from appliances.cn_drive.drive import DriveConfig

    loop, od, peers, drive = ready(panel, clock, Motion.CYCLIC,
                                   config=DriveConfig(command_timeout_cycles=10))
    x, y, vx, vy = 100.0, 150.0, 600.0, 350.0
    for n in range(3000):
        x, y = x + vx * 1e-3, y + vy * 1e-3
        vx = -0.6 * vx if not 40.0 < x < 360.0 else vx
        vy = -0.6 * vy if not 40.0 < y < 260.0 else vy
        u, v = EVENT_CAMERA.table_to_pixel(x, y, BALL_RADIUS_MM)
        put_ball(loop, peers, clock, float(u), float(v), age_ns=0)
        clock.t += 1_000_000
        phase = n % 300
        if who == "mn":
            if phase < 6:  # no panel step, no PReq
                drive.step(valid=False)
            else:
                loop.step()
                drive.step()
        elif who == "drive":
            loop.step()
            if phase < 30:
                continue  # the drive does not run; its PReqs go stale
            drive.dt = 31e-3 if phase == 30 else 1e-3
            drive.step()
        else:
            loop.step()
            drive.dt = 1.7e-3 if n % 2 else 0.3e-3
            drive.step()
    c = drive.drive.counters
    assert c.following_error_faults == 0 and c.command_timeouts == 0
    assert all(a.state is State.OPERATION_ENABLED for a in drive.drive.axes)
