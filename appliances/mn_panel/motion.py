"""The panel's set-point generator for cyclic synchronous position (CiA 402 CSP, 0x6060 = 8).

Why it exists: in profile position mode (PP, 0x6060 = 1) every new target starts a profile that
brakes to a stop on it, so an arm following a ball that rolls at u rad/s stays behind it by the
braking distance u²/(2·a_max), and after a bounce it first brakes for the old target. On the
cell's recordings that lag was 8–12 mm of the moving ball's 11–15 mm p95 tracking error (a
perfect follower of the same estimates: 2.9–3.1 mm; docs/DESIGN.md, "Motion"). A motion
controller that follows a moving object sends the drive a set position every cycle instead, from
a generator that knows the object's speed; this module is that generator, for both axes.

Per new sample (the ball's table position from either vision path, and its joint angles from the
IK the loop has already solved): an alpha-beta filter on the position in table mm (position and
velocity). Its gains are the steady ones for the time T since the previous sample (Kalata's
tracking index λ = r·T², r = ``maneuver``: the ball's unmodelled acceleration over the
estimates' scatter), so one setting serves the event path (a sample a cycle: α ≈ 0.13) and the
frame path (one per 15.6 ms: α ≈ 0.88), from a (re)start at the sample itself, at rest (a
least-squares start, tried first, took its speed from the first few samples' scatter: metres per
second at a millisecond apart). It restarts when a sample lies more than ``gate_mm`` from where
the filter expected it (a jump: another source, the tracker on something else) or after
``hold_s`` without samples. An estimate that far off (from the prediction, or after a quiet
spell from the last sample) on a source that sees the ball every few ms (the event path) waits
for the next one: the filter restarts there when that one confirms the place, and an outlier
followed by silence is never taken (in the cell a ball's last estimate before it came to rest
lay 39 mm away and the arm stayed there for the whole rest; docs/bench_ldsi.md, "Sixteen runs
at high speed"). A frame, a manual target or the home pose is taken at once. (A bounce is no
jump at a sample a millisecond: each sample lands a little off the prediction; a detector of
the residuals' running mean was tried and gained nothing: there the arm's acceleration, not the
filter, bounds the error.) Its speed is used only where it stands ``z`` standard deviations
out of its own scatter (from the samples' scatter, the filter's gains and the time between
them: a still ball's few, scattered estimates look like metres per second of "speed" at first)
and the sample came within twice the source's period for a moving ball (a later one comes from
a ball too slow to tell), and is clipped to ``ball_max_mm_s``.

The target: the filter's position, its speed through the IK's finite difference the joints'
target speed. Between samples it moves on at that speed for at most ``hold_s``, never beyond
where a ball's centre can be (``bounds``: a wall stops it). Without a sample for longer, with no
speed to speak of, or below ``still_mm_s`` (a ball about to rest gives few, scattered estimates)
the target is the last sample itself, at rest: a ball at rest is held where its last estimate
put it, as in PP.

Per cycle and axis: the set position moves at the target's speed plus the speed from which
braking at ``a_max`` stops on the target (the drive's own braking curve,
appliances/common/braking.py, taken relative to the moving target, so a target at constant speed
is followed without lag), within ``v_max``, its speed changing by at most ``a_max`` per second;
toward a wall the target meets within ``wall_s`` no faster than the axis can stop at it (the
ball turns back at the wall; an arm arriving at the ball's speed overshot it by 10–20 mm).
Nothing is predicted beyond the samples: the arm aims where the latest estimate says the ball
is.

Cost: ~2 µs a cycle; while the ball moves two IKs per new sample and per cycle without one, one
more near a wall (12 µs a cycle in all, docs/BENCHMARKS.md, "Cyclic synchronous position").
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

from appliances.cn_drive.process_data import ARM_SPEED_LIMIT_RAD_S, PROFILE_ACCELERATION_RAD_S2
from appliances.common.braking import braking_speed, chase_speed, limited_speed
from appliances.mn_panel.kinematics import Kinematics


@dataclass(frozen=True, slots=True)
class MotionParams:
    """Limits and filter constants of the generator (joint rad, rad/s, rad/s²; table mm; s)."""

    #: the set positions' acceleration: the drive's profile acceleration (0x6083, 200 rad/s²),
    #: below its torque limit so its position loop keeps headroom
    a_max: float = PROFILE_ACCELERATION_RAD_S2
    #: the arm speed limit (3000 rpm through 10:1)
    v_max: float = ARM_SPEED_LIMIT_RAD_S
    #: r of the tracking index λ = r·T² (1/s²): α = 0.13, β = 0.009 for samples 1 ms apart
    maneuver: float = 10_000.0
    #: a sample this far from the filter's prediction restarts it (the estimates scatter ~1 mm)
    gate_mm: float = 6.0
    #: how long the target moves on without a sample; longer: the last sample is held
    hold_s: float = 0.03
    #: below this speed (mm/s) the target is the sample itself, at rest: a ball about to stop
    #: gives few, scattered estimates (LDSI passes little below ~30 mm/s), whose differences
    #: are no speed to carry on
    still_mm_s: float = 50.0
    #: a wall the target meets within this time (s) caps the axes' speed toward it
    wall_s: float = 0.1
    #: the filter's speed is used only when it stands out of its own scatter by this many
    #: standard deviations (from the samples' scatter, the filter's gains and the time between
    #: samples): a still ball's few, scattered estimates look like 0.1-0.5 m/s of speed, which
    #: carried the arm 40 mm off it in a corner
    z: float = 3.0
    #: no ball on this table rolls faster (mm/s): a filter speed beyond is clipped to it
    ball_max_mm_s: float = 1500.0
    #: step of the IK's finite difference for the joints' speed (s)
    diff_s: float = 0.001

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{f.name} must be positive and finite, got {value!r}")


def steady_gains(lam: float) -> tuple[float, float]:
    """The steady-state alpha-beta gains for tracking index λ (Kalata 1984)."""
    root = math.sqrt(lam * lam + 8.0 * lam)
    alpha = ((lam + 4.0) * root - lam * lam - 8.0 * lam) / 8.0
    return alpha, (lam * lam + 4.0 * lam - lam * root) / 4.0


class SetpointGenerator:
    """Both axes' CSP set positions (rad) from the ball samples; step() once per cycle."""

    __slots__ = ("p", "_kin", "_bounds", "x", "y", "vx", "vy", "_k", "_moving", "_raw",
                 "_since", "_target", "_speed", "_last", "_pending", "pos", "vel")

    def __init__(self, kin: Kinematics, params: MotionParams = MotionParams(),
                 bounds: tuple[float, float, float, float] | None = None) -> None:
        """``bounds``: (x_min, x_max, y_min, y_max) table mm a ball's centre stays within (one
        radius inside the walls): a target carried on between samples stops at a wall."""
        self.p = params
        self._kin = kin
        self._bounds = bounds
        self.pos = [0.0, 0.0]  # set positions, rad
        self.vel = [0.0, 0.0]  # their speeds, rad/s
        self._k = 0  # samples since the filter's (re)start; 0: no sample yet
        self._moving = False  # its speed stands out of its scatter (see MotionParams.z)
        self.x = self.y = self.vx = self.vy = 0.0
        self._raw: tuple[float, float] | None = None  # the last sample's joint angles
        self._since = math.inf  # s since the last sample
        self._target = (0.0, 0.0)  # joint target and its speed at the last sample
        self._speed = (0.0, 0.0)
        self._last = (0.0, 0.0)  # the last sample taken (table mm)
        #: an estimate outside the gate (event path), waiting for the next one near it
        self._pending: tuple[float, float] | None = None

    def hold_axis(self, i: int, position: float) -> None:
        """Axis i is not following (not enabled, homing, changing mode): its set position is
        where it is, at rest, so that following starts without a jump."""
        self.pos[i] = position
        self.vel[i] = 0.0

    def sample(self, x_mm: float, y_mm: float, joints: tuple[float, float],
               scatter_mm: float = 1.0, period_s: float = math.inf,
               measured: bool = True) -> None:
        """A new ball position (table mm) and its IK (rad), as the loop has taken it;
        ``scatter_mm``: the standard deviation of such samples (the event path's ~1 mm, a
        frame's ~0.4 mm); ``period_s``: how often the source gives one while the ball moves
        (the event path about every cycle, the frame path every frame): a sample after more
        than twice that comes from a ball too slow for its speed to be told from the
        scatter; ``measured``: an estimate, which may be an outlier (a vision source), not a
        position asked for (manual, home), which is taken as it comes."""
        p = self.p
        since = self._since
        k = self._k
        restart = k == 0 or since > p.hold_s
        if k:
            if since <= p.hold_s:  # where the filter expects it
                px, py = self.x + self.vx * since, self.y + self.vy * since
            else:  # where the target rests: the last sample
                px, py = self._last
            rx, ry = x_mm - px, y_mm - py
            if rx * rx + ry * ry > p.gate_mm * p.gate_mm:
                if measured and 2.0 * period_s <= p.hold_s:
                    # a source that sees the ball every few ms: one estimate far off, alone,
                    # is the tracker on something else (a ball coming to rest whose last
                    # estimate lay 39 mm away was held there for the whole rest); the
                    # filter restarts there when the next estimate confirms the place
                    pend = self._pending
                    self._pending = (x_mm, y_mm)
                    if pend is None or ((x_mm - pend[0]) ** 2 + (y_mm - pend[1]) ** 2
                                        > p.gate_mm * p.gate_mm):
                        return
                restart = True
        self._pending = None
        self._last = (x_mm, y_mm)
        if restart:
            k = 1
            self.x, self.y, self.vx, self.vy = x_mm, y_mm, 0.0, 0.0
            self._moving = False
        elif since <= 0.0:  # a second sample within one step: it replaces the first
            self.x, self.y = x_mm, y_mm
        else:
            k += 1
            alpha, beta = steady_gains(p.maneuver * since * since)
            # the steady filter's speed error, per unit of the samples' scatter over T
            spread = math.sqrt(2.0 * beta * beta / (alpha * (4.0 - 2.0 * alpha - beta)))
            self.x = px + alpha * rx
            self.y = py + alpha * ry
            self.vx += beta * rx / since
            self.vy += beta * ry / since
            sp = math.hypot(self.vx, self.vy)
            if sp > p.ball_max_mm_s:
                self.vx *= p.ball_max_mm_s / sp
                self.vy *= p.ball_max_mm_s / sp
                sp = p.ball_max_mm_s
            self._moving = since <= 2.0 * period_s and sp > p.z * scatter_mm * spread / since
        self._k = k
        self._since = 0.0
        self._raw = joints
        if self._moving:  # else the target is the sample itself (step): no IK to solve
            self._target, self._speed = self._joints(self.x, self.y, self.vx, self.vy)

    def _joints(self, x: float, y: float, vx: float, vy: float
                ) -> tuple[tuple[float, float], tuple[float, float]]:
        """Joint target and speed of a table point moving at (vx, vy): the point kept where a
        ball's centre can be (``bounds``), its speed into a wall it lies against dropped; a
        point the IK refuses falls back to the last sample's own angles, at rest."""
        b = self._bounds
        if b is not None:
            xl, xh, yl, yh = b
            if x <= xl:
                x, vx = xl, (vx if vx > 0.0 else 0.0)
            elif x >= xh:
                x, vx = xh, (vx if vx < 0.0 else 0.0)
            if y <= yl:
                y, vy = yl, (vy if vy > 0.0 else 0.0)
            elif y >= yh:
                y, vy = yh, (vy if vy < 0.0 else 0.0)
        kin, h = self._kin, self.p.diff_s
        try:
            t0 = kin.inverse(x, y)
            t1 = kin.inverse(x + vx * h, y + vy * h)
        except ValueError:
            return self._raw, (0.0, 0.0)  # type: ignore[return-value]
        return t0, ((t1[0] - t0[0]) / h, (t1[1] - t0[1]) / h)

    def _wall(self, x: float, y: float, vx: float, vy: float) -> tuple[float, float] | None:
        """The joint angles of where a target at (x, y) moving at (vx, vy) meets the bounds, if
        it does within ``wall_s``; else None."""
        b = self._bounds
        if b is None:
            return None
        xl, xh, yl, yh = b
        t = self.p.wall_s
        if vx < 0.0:
            t = min(t, (xl - x) / vx)
        elif vx > 0.0:
            t = min(t, (xh - x) / vx)
        if vy < 0.0:
            t = min(t, (yl - y) / vy)
        elif vy > 0.0:
            t = min(t, (yh - y) / vy)
        if t >= self.p.wall_s:
            return None
        t = t if t > 0.0 else 0.0
        try:
            return self._kin.inverse(min(max(x + vx * t, xl), xh), min(max(y + vy * t, yl), yh))
        except ValueError:
            return None

    def idle(self, dt: float) -> None:
        """dt seconds pass with no set position asked for (profile position): the filter keeps
        its time, so following can start from it."""
        self._since += dt

    def step(self, dt: float, cycle: float | None = None) -> tuple[float, float]:
        """Advance dt seconds, the time since the last step; the set positions for this
        cycle's PReq. ``cycle``: the POWERLINK cycle; a longer dt (the MN stalled, no PReq
        went) is coasted at the axes' speeds but for its last cycle, as the drive carried its
        set positions on meanwhile (appliances/cn_drive/axis.py, ``Axis.extrapolate``):
        integrated in one step, the stall made the next set position jump and tripped the
        drive's following error."""
        p = self.p
        self._since += dt
        since = self._since
        if self._raw is None:  # no sample yet: stay
            return (self.pos[0], self.pos[1])
        if cycle is not None and dt > 1.5 * cycle:
            coast = dt - cycle
            self.pos[0] += self.vel[0] * coast
            self.pos[1] += self.vel[1] * coast
            dt = cycle
        x, y, vx, vy = self.x, self.y, self.vx, self.vy
        wall = None
        if (since > p.hold_s or not self._moving
                or vx * vx + vy * vy < p.still_mm_s * p.still_mm_s):
            # no recent sample, a track too young for a speed, or a ball about to rest: the
            # sample itself, as in PP
            (t0, t1), u0, u1 = self._raw, 0.0, 0.0
        else:
            # where the target is at the end of this step: the sample carried on at its speed
            # from the step it came in (a sample each step: the sample itself)
            if since > dt:
                lead = since - dt
                x, y = x + vx * lead, y + vy * lead
                (t0, t1), (u0, u1) = self._joints(x, y, vx, vy)
            else:
                (t0, t1), (u0, u1) = self._target, self._speed
            wall = self._wall(x, y, vx, vy)
        return (self._axis(0, t0, u0, dt, None if wall is None else wall[0]),
                self._axis(1, t1, u1, dt, None if wall is None else wall[1]))

    def _axis(self, i: int, target: float, speed: float, dt: float, wall: float | None) -> float:
        """One axis one step toward `target` (where it is at the end of the step), moving at
        `speed`: the gap is taken against the target at the step's start, so the speed term
        and the braking curve's landing step together end on it. `wall`: the angle where the
        target meets a wall; the axis moves toward it no faster than it can stop there (the
        ball turns back at the wall, an arm that arrives at speed would overshoot it)."""
        p = self.p
        pos, v = self.pos[i], self.vel[i]
        want = chase_speed(target - speed * dt - pos, speed, p.a_max, dt)
        if wall is not None:
            w = wall - pos
            if w > 0.0 and want > 0.0:
                cap = braking_speed(w, p.a_max, dt)
                want = cap if want > cap else want
            elif w < 0.0 and want < 0.0:
                cap = braking_speed(-w, p.a_max, dt)
                want = -cap if want < -cap else want
        v = limited_speed(v, want, p.v_max, p.a_max * dt)
        pos += v * dt
        self.vel[i], self.pos[i] = v, pos
        return pos
