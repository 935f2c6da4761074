"""The discrete braking curve both ends of the drive's motion use (the drive's profile generator
and CSP set-point filter, appliances/cn_drive/axis.py; the panel's set-point generator,
appliances/mn_panel/motion.py), so that what one plans the other can follow."""
from __future__ import annotations

import math


def braking_speed(gap: float, a_max: float, dt: float) -> float:
    """The largest speed from which braking at a_max, one step of dt at a time, stops within
    `gap` (≥ 0): k steps cover a_max·dt²·k(k+1)/2, solved for a fractional k; the gap itself
    in one step when that is less (land on it)."""
    dv = a_max * dt
    v = dv * (math.sqrt(1.0 + 8.0 * gap / (dv * dt)) - 1.0) * 0.5
    return gap / dt if gap <= v * dt else v
