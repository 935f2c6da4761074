"""The MN's cycle timer: keep a drift-free grid on CLOCK_MONOTONIC.

A plain sleep on Linux overshoots by the timer slack (50 µs by default; the runtime sets 1 ns)
plus the wake-up latency of an idle core, so the loop sleeps to ``spin_ns`` before the deadline
and spins the rest.
"""
from __future__ import annotations

import time

from epl.clock import mono_ns


def sleep_until(deadline_ns: int, spin_ns: int = 100_000) -> int:
    """Sleep, then spin, until CLOCK_MONOTONIC reaches ``deadline_ns``; returns the time."""
    now = mono_ns()
    rest = deadline_ns - now - spin_ns
    if rest > 0:
        time.sleep(rest / 1e9)
    now = mono_ns()
    while now < deadline_ns:
        now = mono_ns()
    return now
