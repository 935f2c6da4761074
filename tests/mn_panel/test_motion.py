"""The panel's set-point generator for CSP: follows a moving ball without the braking lag of
profile position, ends exactly on a still ball's last estimate, keeps the motion limits."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings, strategies as st

from appliances.mn_panel.kinematics import Kinematics
from appliances.mn_panel.motion import MotionParams, SetpointGenerator, steady_gains

KIN = Kinematics()
DT = 0.001


def tcp(gen: SetpointGenerator) -> tuple[float, float]:
    return KIN.forward(gen.pos[0], gen.pos[1])


def at_rest_on(x: float, y: float, params: MotionParams = MotionParams(),
               bounds: tuple[float, float, float, float] | None = None) -> SetpointGenerator:
    gen = SetpointGenerator(KIN, params, bounds)
    j = KIN.inverse(x, y)
    gen.hold_axis(0, j[0])
    gen.hold_axis(1, j[1])
    return gen


def feed(gen: SetpointGenerator, x: float, y: float) -> tuple[float, float]:
    gen.sample(x, y, KIN.inverse(x, y))
    return gen.step(DT)


@settings(max_examples=60, deadline=None)
@given(st.floats(1e-6, 100.0))
def test_steady_gains_are_kalatas(lam: float) -> None:
    alpha, beta = steady_gains(lam)
    assert 0.0 < alpha < 1.0 and 0.0 < beta < 2.0
    # the steady state of the alpha-beta filter: λ² = β² / (1 − α)
    assert beta * beta / (1.0 - alpha) == pytest.approx(lam * lam, rel=1e-6)


def test_without_a_sample_the_axes_stay() -> None:
    gen = at_rest_on(200.0, 150.0)
    before = tuple(gen.pos)
    for _ in range(50):
        assert gen.step(DT) == before


def test_a_ball_at_constant_speed_is_followed_without_lag() -> None:
    """Profile position keeps the arm a braking distance behind a moving target; the generator
    feeds the target's speed forward and closes the gap."""
    x0, y0, vx = 100.0, 150.0, 300.0  # mm, mm/s
    gen = at_rest_on(x0, y0)
    worst = 0.0
    for n in range(400):
        x = x0 + vx * n * DT
        feed(gen, x, y0)
        if n >= 250:  # after the start: the set position is on the ball
            fx, fy = tcp(gen)
            worst = max(worst, math.hypot(fx - x, fy - y0))
    assert worst < 0.3, worst


def test_a_still_ball_is_held_exactly_on_its_last_estimate() -> None:
    gen = at_rest_on(100.0, 150.0)
    for n in range(200):  # rolling in, then no more events: no more samples
        feed(gen, 100.0 + 0.2 * n, 150.0)
    last = KIN.inverse(100.0 + 0.2 * 199, 150.0)
    for _ in range(400):
        gen.step(DT)
    assert gen.pos[0] == pytest.approx(last[0], abs=1e-9)
    assert gen.pos[1] == pytest.approx(last[1], abs=1e-9)
    assert gen.vel == [0.0, 0.0]


def test_a_jump_restarts_the_filter_at_the_new_sample() -> None:
    """A sample far from the prediction (another source, the tracker on something else) is a
    new track: taken as it is, at rest, not averaged with the old one."""
    gen = at_rest_on(100.0, 150.0)
    for n in range(100):
        feed(gen, 100.0 + 0.3 * n, 150.0)
    assert gen.vx == pytest.approx(300.0, rel=0.01)
    feed(gen, 250.0, 100.0)  # 50 mm away
    assert (gen.x, gen.y, gen.vx, gen.vy) == (250.0, 100.0, 0.0, 0.0)


EVENT_PERIOD = 0.002  # the event path's period, as the panel passes it


def slow_track(gen: SetpointGenerator, n: int = 200) -> tuple[float, float]:
    """A ball rolling at 25 mm/s, an estimate a cycle from the event path; its last one."""
    for k in range(n):
        x = 300.0 + 0.025 * k
        gen.sample(x, 150.0, KIN.inverse(x, 150.0), 1.0, EVENT_PERIOD)
        gen.step(DT)
    return x, 150.0


@pytest.mark.parametrize("gap_cycles", [1, 34])
def test_one_estimate_far_off_then_silence_is_not_followed(gap_cycles: int) -> None:
    """In the cell a ball coming to rest gave one last estimate 39 mm from it (34 ms after the
    one before, then none for 3.9 s) and the arm was held there for the whole rest: on the event
    path a jump is taken when the next estimate confirms it."""
    gen = at_rest_on(300.0, 150.0)
    last = slow_track(gen)
    for _ in range(gap_cycles - 1):
        gen.step(DT)
    gen.sample(335.0, 170.0, KIN.inverse(335.0, 170.0), 1.0, EVENT_PERIOD)
    for _ in range(2000):
        gen.step(DT)
    fx, fy = tcp(gen)
    assert math.hypot(fx - last[0], fy - last[1]) < 0.1, (fx, fy)


def test_a_jump_the_next_estimate_confirms_is_followed() -> None:
    gen = at_rest_on(300.0, 150.0)
    slow_track(gen)
    for x in (335.0, 335.4):
        gen.sample(x, 170.0, KIN.inverse(x, 170.0), 1.0, EVENT_PERIOD)
        gen.step(DT)
    assert (gen.x, gen.y, gen.vx, gen.vy) == (335.4, 170.0, 0.0, 0.0)  # restarted there
    for _ in range(2000):
        gen.step(DT)
    fx, fy = tcp(gen)
    assert math.hypot(fx - 335.4, fy - 170.0) < 0.1, (fx, fy)


def test_an_outlier_between_estimates_leaves_the_track_as_it_was() -> None:
    gen = at_rest_on(100.0, 150.0)
    for n in range(100):
        gen.sample(100.0 + 0.3 * n, 150.0, KIN.inverse(100.0 + 0.3 * n, 150.0), 1.0,
                   EVENT_PERIOD)
        gen.step(DT)
    gen.sample(60.0, 200.0, KIN.inverse(60.0, 200.0), 1.0, EVENT_PERIOD)  # far off, alone
    gen.step(DT)
    x = 100.0 + 0.3 * 101
    gen.sample(x, 150.0, KIN.inverse(x, 150.0), 1.0, EVENT_PERIOD)  # the ball again
    assert gen.vx == pytest.approx(300.0, rel=0.02) and gen.x == pytest.approx(x, abs=0.2)


@pytest.mark.parametrize("measured, period", [(False, EVENT_PERIOD), (True, 0.016)])
def test_a_target_asked_for_and_a_frame_are_taken_at_once(measured: bool, period: float) -> None:
    """A manual target or the home pose is no estimate that can be an outlier; a frame comes
    15.6 ms after the last, too late for one to confirm another within the hold time."""
    gen = at_rest_on(300.0, 150.0)
    slow_track(gen)
    gen.sample(200.0, 100.0, KIN.inverse(200.0, 100.0), 0.01, period, measured=measured)
    assert (gen.x, gen.y) == (200.0, 100.0)


def test_between_frames_the_target_moves_on_at_the_ball_s_speed() -> None:
    """The frame path's 64 samples per second: the set position moves every cycle, not in a
    stair of 4.7 mm steps, and stays within a cycle's travel of the ball at its last frame,
    carried on."""
    x0, y0, vx = 100.0, 150.0, 300.0
    gen = at_rest_on(x0, y0)
    last_x, steps = None, []
    for n in range(600):
        if n % 16 == 0:
            gen.sample(x0 + vx * n * DT, y0, KIN.inverse(x0 + vx * n * DT, y0))
        gen.step(DT)
        fx, _ = tcp(gen)
        if n >= 400:
            steps.append(fx - last_x)
            ball = x0 + vx * (n // 16 * 16) * DT + vx * (n % 16) * DT
            assert abs(fx - ball) < 0.5, (n, fx - ball)
        last_x = fx
    assert max(steps) < 0.5 and min(steps) > 0.1  # ~0.3 mm each cycle


@settings(max_examples=40, deadline=None)
@given(x=st.floats(60.0, 340.0), y=st.floats(60.0, 240.0), tx=st.floats(60.0, 340.0),
       ty=st.floats(60.0, 240.0))
def test_a_new_target_is_reached_within_the_limits(x, y, tx, ty) -> None:
    """One sample (a manual target, the home pose): a time-optimal move that ends on it."""
    p = MotionParams()
    gen = at_rest_on(x, y)
    want = KIN.inverse(tx, ty)
    gen.sample(tx, ty, want)
    prev = list(gen.vel)
    for _ in range(3000):
        gen.step(DT)
        for i in range(2):
            assert abs(gen.vel[i]) <= p.v_max + 1e-9
            assert abs(gen.vel[i] - prev[i]) <= p.a_max * DT * (1 + 1e-9)
        prev = list(gen.vel)
    assert gen.pos[0] == pytest.approx(want[0], abs=1e-9)
    assert gen.pos[1] == pytest.approx(want[1], abs=1e-9)


def test_bad_parameters_refused() -> None:
    with pytest.raises(ValueError, match="a_max"):
        MotionParams(a_max=0.0)
    with pytest.raises(ValueError, match="hold_s"):
        MotionParams(hold_s=math.nan)


def _bounce(gen: SetpointGenerator) -> float:
    """A ball at 800 mm/s into the x = 380 mm contact line, back at 320 mm/s: the farthest x
    the set position's TCP reaches."""
    x, far = 300.0, 0.0
    for n in range(300):
        if x < 380.0 and n < 100:
            x = min(x + 0.8, 380.0)
        else:
            x -= 0.32
        feed(gen, x, 150.0)
        far = max(far, tcp(gen)[0])
    return far


def test_the_arm_stops_at_a_wall_the_ball_bounces_off() -> None:
    """Carried on at the ball's speed the arm would overshoot the wall while the ball comes
    back; with the table's bounds it brakes in time to stop there."""
    assert _bounce(at_rest_on(300.0, 150.0, bounds=(20.0, 380.0, 20.0, 280.0))) < 381.0
    assert _bounce(at_rest_on(300.0, 150.0)) > 385.0  # without them: past the wall


def test_two_samples_within_one_step_the_second_replaces_the_first() -> None:
    gen = at_rest_on(100.0, 150.0)
    feed(gen, 100.0, 150.0)
    gen.sample(101.0, 150.0, KIN.inverse(101.0, 150.0))
    gen.sample(102.0, 151.0, KIN.inverse(102.0, 151.0))  # no step between: no time, no speed
    assert (gen.x, gen.y) == (102.0, 151.0) and math.isfinite(gen.vx)
    for _ in range(500):
        gen.step(DT)
    assert tcp(gen) == pytest.approx((102.0, 151.0), abs=1e-6)
