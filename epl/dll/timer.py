"""The MN's cycle timer: a drift-free grid on CLOCK_MONOTONIC, kept with little spinning.

A sleep on Linux wakes late by the timer slack (the runtime sets 1 ns) plus the wake-up latency
of the core (tens of µs here, more under load). The timer therefore sleeps to a margin before
the deadline and spins the rest; the margin follows how late this process's sleeps actually
wake (it rises at once to a late wake-up and decays slowly, so it sits near the upper end of
recent wake-ups), bounded by ``max_spin_ns``. A real-time process on a quiet core hardly spins;
a loaded one spins no longer than its wake-ups need. docs/DESIGN.md, "Timing".
"""
from __future__ import annotations

import time

from epl.clock import mono_ns

#: the margin never sinks below this (the cost of the sleep call itself)
MIN_MARGIN_NS = 5_000
#: each on-time wake-up lowers the margin by 1/DECAY of its distance to the lateness seen
DECAY = 64


class CycleTimer:
    """Sleep, then spin, until a deadline; see the module doc."""

    __slots__ = ("max_spin_ns", "margin_ns", "late_max_ns", "wakeups")

    def __init__(self, max_spin_ns: int = 100_000) -> None:
        self.max_spin_ns = max_spin_ns
        self.margin_ns = min(max_spin_ns, 20_000)
        self.late_max_ns = 0  # latest wake-up seen (after the sleep's target), ns
        self.wakeups = 0

    def sleep_until(self, deadline_ns: int) -> int:
        """Return at (or after) `deadline_ns`, CLOCK_MONOTONIC; returns the time."""
        margin = self.margin_ns
        target = deadline_ns - margin
        now = mono_ns()
        if target > now:
            time.sleep((target - now) / 1e9)
            now = mono_ns()
            late = now - target
            self.wakeups += 1
            if late > self.late_max_ns:
                self.late_max_ns = late
            if late > margin:  # woke later than the margin: spin more from now on
                margin = late
            else:
                margin -= (margin - late) // DECAY
            cap = self.max_spin_ns
            self.margin_ns = cap if margin > cap else MIN_MARGIN_NS if margin < MIN_MARGIN_NS \
                else margin
        while now < deadline_ns:
            now = mono_ns()
        return now


def sleep_until(deadline_ns: int, spin_ns: int = 100_000) -> int:
    """Sleep, then spin `spin_ns`, until CLOCK_MONOTONIC reaches ``deadline_ns`` (a fixed
    margin, for loops that keep no timer of their own); returns the time."""
    now = mono_ns()
    rest = deadline_ns - now - spin_ns
    if rest > 0:
        time.sleep(rest / 1e9)
    now = mono_ns()
    while now < deadline_ns:
        now = mono_ns()
    return now
