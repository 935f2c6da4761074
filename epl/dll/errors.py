"""The data link layer's error counters (DS 301 §4.7): threshold counters as the standard
defines them. The cycle engines count; NMT acts when a counter signals (DLL_ERROR)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(slots=True)
class ThresholdCounter:
    """A DLL error threshold counter (DS 301 §4.7.4): +8 per error, −1 per good cycle.

    ``cumulative`` counts every error (CumulativeCnt_U32), ``count`` is ThresholdCnt_U32, and
    reaching ``threshold`` (Threshold_U32; 0 disables) signals the error to NMT and starts
    over.
    """

    threshold: int = 15
    count: int = 0
    cumulative: int = 0
    signalled: int = 0

    def error(self) -> bool:
        """Count one error; True when the threshold is reached (the caller acts on it)."""
        self.cumulative += 1
        self.count += 8
        if self.threshold and self.count >= self.threshold:
            self.count = 0
            self.signalled += 1
            return True
        return False

    def good(self) -> None:
        if self.count:
            self.count -= 1
