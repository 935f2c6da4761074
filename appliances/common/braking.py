"""The discrete braking curve and the tracking law both ends of the drive's motion use (the
drive's profile generator and CSP set-point filter, appliances/cn_drive/axis.py; the panel's
set-point generator, appliances/mn_panel/motion.py), so that what one plans the other can
follow."""
from __future__ import annotations

import math


def braking_speed(gap: float, a_max: float, dt: float) -> float:
    """The largest speed from which braking at a_max, one step of dt at a time, stops within
    `gap` (≥ 0): k steps cover a_max·dt²·k(k+1)/2, solved for a fractional k; the gap itself
    in one step when that is less (land on it)."""
    dv = a_max * dt
    v = dv * (math.sqrt(1.0 + 8.0 * gap / (dv * dt)) - 1.0) * 0.5
    return gap / dt if gap <= v * dt else v


def chase_speed(gap: float, speed: float, a_max: float, dt: float) -> float:
    """The speed toward a target `gap` away (signed, taken at the step's start) that moves at
    `speed`: its own speed plus the braking-curve speed that closes the gap, so a target at
    constant speed is followed without lag and a still one is stopped on."""
    rel = braking_speed(-gap if gap < 0.0 else gap, a_max, dt)
    return speed + rel if gap >= 0.0 else speed - rel


def limited_speed(v: float, want: float, v_max: float, dv_max: float) -> float:
    """`want` within ±v_max, reached from `v` by a change of at most dv_max."""
    want = v_max if want > v_max else -v_max if want < -v_max else want
    return v + dv_max if want > v + dv_max else v - dv_max if want < v - dv_max else want
