"""One servo axis: profile generator, cascaded position/velocity loop, motor torque limit.

Units are load-side (arm) radians, rad/s and rad/s². The motor turns `gear_ratio` times faster
than the arm; its nominal 3000 rpm (paper, II: B&R synchronous motors) is the speed limit.

The cycle, as a drive runs it:
1. the set position p_set: in profile position the profile generator moves it toward the target
   with |v| <= v_max and |a| <= a_max (discrete-time braking curve, so it lands on the target
   without overshoot); in cyclic synchronous position the target IS the set position at the end
   of the cycle (the MN's set-point generator shapes it), reached by linear interpolation over
   the cycle, its speed the velocity feed-forward, wherever the motor can follow it; a target
   it cannot follow (after a stall) is approached at a_max instead (`_cyclic_speed`);
2. the position loop (P gain kv, 1/s, on the error at the start of the cycle, plus velocity and
   acceleration feed-forward of the profile) gives a velocity command, clipped to v_max;
3. the velocity loop + motor follow it as a first-order lag (tau_s) whose acceleration the torque
   limit caps at a_motor (> a_max, the headroom the position loop needs to catch up);
4. following error = p_set − p_act (0x60F4).
Braking (quick stop, fault reaction) ramps the actual velocity to zero at the quick stop
deceleration with the position loop off; without torque (power stage off, STO) the arm coasts to
rest on friction. In both, p_set tracks p_act, so no following error builds up.

Mode codes are ints (not an enum) because this runs every cycle for every axis.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from appliances.cn_drive.process_data import GEAR_RATIO, MOTOR_RPM, PROFILE_ACCELERATION_RAD_S2
from appliances.common.braking import braking_speed, chase_speed, limited_speed

RPM_TO_RAD_S = 2.0 * math.pi / 60.0

#: control modes of Axis.step
MODE_POSITION = 0  # track the target through the profile generator and the position loop
MODE_BRAKE = 1  # velocity ramp to zero at decel_quick_stop, then hold
MODE_OFF = 2  # no torque: coast on friction
MODE_CYCLIC = 3  # the target is this cycle's set position (CSP), interpolated over the cycle


@dataclass(frozen=True, slots=True)
class AxisParams:
    """Limits and loop figures of one axis (the drive's parameter objects in brackets).

    Defaults: 3000 rpm motor through a 10:1 gearbox gives 31.4 rad/s (300 rpm) at the arm; the
    worst spot of the table needs ≈ 18 rad/s per m/s of TCP speed (fivebar.FiveBarGeometry), so
    the TCP can follow ≥ 1.7 m/s everywhere, well above the ball's speeds. a_max 200 rad/s²
    reaches full speed in 157 ms. With velocity and acceleration feed-forward the loop follows
    the profile within ≈ 0.5 mrad; the following-error window 0.02 rad (≈ 4 mm at the 220 mm
    link) is 40x that, so only a real fault (a blocked arm, too little torque) trips it.
    """

    motor_rpm: float = MOTOR_RPM  # nominal motor speed
    gear_ratio: float = GEAR_RATIO  # motor turns per arm turn
    a_max: float = PROFILE_ACCELERATION_RAD_S2  # profile acceleration/deceleration (0x6083/0x6084)
    decel_quick_stop: float = 300.0  # quick stop deceleration, rad/s² (0x6085)
    a_motor: float = 300.0  # torque limit as arm acceleration, rad/s²
    coast_decel: float = 20.0  # friction deceleration without torque, rad/s²
    kv: float = 150.0  # position loop gain, 1/s
    tau_s: float = 0.002  # velocity loop + motor time constant, s
    following_error_window: float = 0.02  # rad (0x6065)
    following_error_timeout_s: float = 0.005  # s (0x6066)
    target_window: float = 1e-4  # rad: target reached within this of the target (0x6067)
    loop_period_s: float = 0.001  # the drive's position loop period (bus cycles may be longer)
    position_min: float = -math.inf  # software position limits, rad (0x607D)
    position_max: float = math.inf

    def __post_init__(self) -> None:
        for name in ("motor_rpm", "gear_ratio", "a_max", "decel_quick_stop", "a_motor",
                     "coast_decel", "kv", "tau_s", "following_error_window", "target_window",
                     "loop_period_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be positive and finite, got {value!r}")
        if self.following_error_timeout_s < 0.0:
            raise ValueError("following_error_timeout_s must be >= 0")
        if self.a_motor < max(self.a_max, self.decel_quick_stop):
            raise ValueError(f"a_motor={self.a_motor} must be >= a_max={self.a_max} and >= "
                             f"decel_quick_stop={self.decel_quick_stop}: the motor cannot follow "
                             "a ramp it has no torque for")
        if not self.position_min < self.position_max:
            raise ValueError("position_min must be below position_max")

    @property
    def v_max(self) -> float:
        """Arm speed limit, rad/s: nominal motor speed through the gearbox."""
        return self.motor_rpm * RPM_TO_RAD_S / self.gear_ratio


class Axis:
    """State of one axis. step() is the hot path: plain floats, no allocation."""

    __slots__ = ("p", "_vmax", "_amax", "_aqs", "_amot", "_coast", "_kv", "_tau", "_pmin",
                 "_pmax", "p_set", "v_set", "p_act", "v_act", "a_act", "target", "limited",
                 "_clamped", "_lag_dt", "_lag", "_loop_dt", "_v_ip", "_prev_target", "_cyc",
                 "_ferr_t", "ferr_tripped", "blocked")

    def __init__(self, params: AxisParams, position: float = 0.0) -> None:
        self.p = params
        self._vmax = params.v_max
        self._amax = params.a_max
        self._aqs = params.decel_quick_stop
        self._amot = params.a_motor
        self._coast = params.coast_decel
        self._kv = params.kv
        self._tau = params.tau_s
        self._pmin = params.position_min
        self._pmax = params.position_max
        self.p_set = self.p_act = self.target = position
        self.v_set = self.v_act = self.a_act = 0.0
        self.limited = False  # a limit clipped something this cycle (statusword bit 11)
        self._clamped = False  # the target sits on a software limit
        self._lag_dt = self._lag = 0.0
        self._loop_dt = params.loop_period_s
        self._v_ip = 0.0  # MODE_CYCLIC: the set position's speed over this cycle
        self._prev_target = position  # MODE_CYCLIC: the last cycle's target
        self._cyc = False  # the last step was MODE_CYCLIC (its target a set position)
        self._ferr_t = 0.0  # how long the following error has been outside its window
        self.ferr_tripped = False
        self.blocked = False  # the arm is mechanically blocked (plant fault injection)

    @property
    def following_error(self) -> float:
        return self.p_set - self.p_act

    def set_target(self, target: float) -> None:
        """New target (physical rad), clamped to the software limits (bit 11 when clamped)."""
        if target < self._pmin:
            target, self._clamped = self._pmin, True
        elif target > self._pmax:
            target, self._clamped = self._pmax, True
        else:
            self._clamped = False
        self.target = target

    def _cyclic_speed(self, dt: float) -> bool:
        """MODE_CYCLIC: the set position's speed over this cycle (``_v_ip``); True when it
        lands on the target. It does whenever the motor can follow (within v_max, the speed
        change within a_motor): the MN's generator shapes its set positions so. A set position
        it cannot follow (after a stall of the drive or the MN the next one may lie tens of mrad
        ahead: taken in one cycle it tripped the following error) is approached as a moving
        target, the braking curve at a_max on top of the targets' own speed."""
        target, p_set, v_set = self.target, self.p_set, self.v_set
        u = (target - self._prev_target) / dt if self._cyc else 0.0
        self._prev_target = target
        self._cyc = True
        v = (target - p_set) / dt
        dv_mot = self._amot * dt
        # landing is followable: within v_max, a speed change the motor can make, and at the
        # targets' own speed (landing fast on a target that stays would overshoot it next)
        if (-self._vmax <= v <= self._vmax and -dv_mot <= v - v_set <= dv_mot
                and -dv_mot <= v - u <= dv_mot):
            self._v_ip = v
            return True
        want = chase_speed(target - u * dt - p_set, u, self._amax, dt)
        self._v_ip = limited_speed(v_set, want, self._vmax, self._amax * dt)
        self.limited = True
        return False

    def extrapolate(self, dt: float) -> None:
        """MODE_CYCLIC without a new set position: the target moves on at the last cycle's
        interpolation speed for dt seconds (within the software limits)."""
        self.set_target(self.target + self._v_ip * dt)

    def hold(self) -> None:
        """Stop where the set position is now (e.g. after homing)."""
        self.target = self.p_set

    def _profile(self, dt: float) -> None:
        amax, vmax = self._amax, self._vmax
        e = self.target - self.p_set
        v = self.v_set
        dv_max = amax * dt
        if e == 0.0 and v == 0.0:
            return
        vdes = braking_speed(-e if e < 0.0 else e, amax, dt)
        if vdes > vmax:
            vdes = vmax
        if e < 0.0:
            vdes = -vdes
        dv = vdes - v
        if dv > dv_max:
            dv, self.limited = dv_max, True
        elif dv < -dv_max:
            dv, self.limited = -dv_max, True
        v += dv
        self.v_set = v
        self.p_set += v * dt
        if -1e-12 < self.target - self.p_set < 1e-12 and -dv_max <= v <= dv_max:
            # on target: snap the position; the speed comes to 0 on the next step, so the set
            # speed never changes by more than amax·dt in one step
            self.p_set = self.target

    def _motor(self, dt: float, v_cmd: float, a_lim: float, lag: float) -> None:
        """Velocity loop + motor: first-order lag toward v_cmd, acceleration capped at a_lim."""
        if self.blocked:
            self.a_act = -self.v_act / dt
            self.v_act = 0.0
            return
        dv = (v_cmd - self.v_act) * lag
        dmax = a_lim * dt
        if dv > dmax:
            dv = dmax
        elif dv < -dmax:
            dv = -dmax
        self.v_act += dv
        self.a_act = dv / dt
        self.p_act += self.v_act * dt

    def step(self, dt: float, mode: int) -> None:
        """Advance one cycle of dt seconds in a control mode (MODE_*).

        A drive closes its loops at its own rate whatever the bus cycle: a cycle longer than
        loop_period_s runs as several equal loop steps (a 10 ms cycle: 10 steps of 1 ms).
        """
        self.limited = self._clamped
        reach = False
        if mode == MODE_CYCLIC:
            reach = self._cyclic_speed(dt)
        else:
            self._cyc = False
        if dt > self._loop_dt:
            n = math.ceil(dt / self._loop_dt - 1e-9)
            h = dt / n
            for _ in range(n):
                self._step(h, mode)
        else:
            self._step(dt, mode)
        if reach:
            self.p_set = self.target  # the interpolation's end, without the sum's rounding

    def _step(self, dt: float, mode: int) -> None:
        if mode == MODE_POSITION or mode == MODE_CYCLIC:
            # the loop sees set and actual position at the same instant (start of the cycle) and
            # feeds forward the set position's velocity for the cycle ahead
            e = self.p_set - self.p_act
            v0 = self.v_set
            if mode == MODE_POSITION:
                self._profile(dt)
            else:
                self.v_set = self._v_ip
                self.p_set += self._v_ip * dt
            if dt != self._lag_dt:  # the lag factor is recomputed only when the cycle changes
                self._lag_dt, self._lag = dt, 1.0 - math.exp(-dt / self._tau)
            lag = self._lag
            # acceleration feed-forward cancels the velocity loop's lag on the profile's ramps
            v_cmd = self.v_set + (self.v_set - v0) * (1.0 / lag - 1.0) + self._kv * e
            vmax = self._vmax
            if v_cmd > vmax:
                v_cmd, self.limited = vmax, True
            elif v_cmd < -vmax:
                v_cmd, self.limited = -vmax, True
            self._motor(dt, v_cmd, self._amot, lag)
            return
        # braking or coasting: ramp the actual speed to zero, set position follows actual
        decel = self._aqs if mode == MODE_BRAKE else self._coast
        v = self.v_act
        dmax = decel * dt
        if self.blocked or -dmax <= v <= dmax:
            self.a_act = -v / dt
            self.v_act = 0.0
        else:
            dv = -dmax if v > 0.0 else dmax
            self.v_act = v + dv
            self.a_act = dv / dt
        if not self.blocked:
            self.p_act += self.v_act * dt
        self.p_set, self.v_set, self.target = self.p_act, self.v_act, self.p_act
        self._clamped = False
        self._ferr_t = 0.0

    def check_following_error(self, dt: float) -> bool:
        """True once |p_set − p_act| has stayed above the window for longer than the timeout."""
        e = self.p_set - self.p_act
        if -self.p.following_error_window <= e <= self.p.following_error_window:
            self._ferr_t = 0.0
            return False
        self._ferr_t += dt
        return self._ferr_t > self.p.following_error_timeout_s

    def target_reached(self) -> bool:
        w = self.p.target_window
        return (self.v_set == 0.0 and -w <= self.target - self.p_act <= w
                and -1e-3 < self.v_act < 1e-3)
