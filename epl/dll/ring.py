"""A fixed-size ring of recent samples, cheap to append from the cycle, cheap to summarise.

The cycle appends one integer per event (a few hundred ns); a side thread summarises the
last N samples with numpy in microseconds, instead of copying and sorting Python lists while
holding the GIL the cycle needs. The MN keeps one per CN (PReq -> PRes), the panel its
latencies and the Modbus updates, the camera its batch costs and latency parts.
"""
from __future__ import annotations

from array import array

import numpy as np


class SampleRing:
    __slots__ = ("_buf", "_mask", "count")

    def __init__(self, size_pow2: int = 4096) -> None:
        if size_pow2 & (size_pow2 - 1):
            raise ValueError("size must be a power of two")
        # an array.array: storing one int into it from Python costs a fraction of a numpy
        # item assignment; numpy reads it in place (np.frombuffer) for the summaries
        self._buf = array("q", bytes(8 * size_pow2))
        self._mask = size_pow2 - 1
        self.count = 0

    def append(self, value: int) -> None:
        self._buf[self.count & self._mask] = value
        self.count += 1

    def values(self) -> np.ndarray:
        """The retained samples (oldest first is not guaranteed: order does not matter here)."""
        n = min(self.count, self._mask + 1)
        return np.frombuffer(self._buf, dtype=np.int64, count=n).copy()

    def newest(self, n: int | None = None) -> np.ndarray:
        """The newest ``n`` retained samples (all, if None), oldest first (a copy)."""
        size = self._mask + 1
        m = min(self.count, size) if n is None else max(min(self.count, size, n), 0)
        end = self.count & self._mask
        return np.frombuffer(self._buf, dtype=np.int64)[np.arange(end - m, end) & self._mask]

    def __len__(self) -> int:
        return min(self.count, self._mask + 1)

    def summary(self, n: int | None = None, per: float = 1000.0) -> dict[str, float]:
        """order_stats of the newest ``n`` retained samples (all, if None), divided by ``per``
        (default ns -> µs)."""
        return order_stats(self.values() if n is None else self.newest(n), per)


def order_stats(v: np.ndarray, per: float = 1000.0, *, is_sorted: bool = False
                ) -> dict[str, float]:
    """n, p50 (the n // 2-th smallest), p99 (the 99 n // 100-th), max and mean of the samples,
    divided by ``per``; zeros for none. Unsorted samples are partitioned (O(n)), not sorted: the
    status thread summarises every CN's ring four times a second and holds the GIL the cycle
    needs; pass ``is_sorted`` for samples the caller sorted anyway (the panel's histogram)."""
    n = len(v)
    if not n:
        return {"n": 0, "p50": 0.0, "p99": 0.0, "max": 0.0, "mean": 0.0}
    i50, i99 = n // 2, (99 * n) // 100
    if not is_sorted:
        v = np.partition(v, (i50, i99, n - 1))
    # the mean as sum / n: an int64 sum is exact, and v.mean() converts every sample to float64
    # first (4,096 samples: 7.0 -> 1.9 µs; the MN's status snapshot at 100 CNs 2.7 -> 2.1 ms)
    return {"n": n, "p50": float(v[i50]) / per, "p99": float(v[i99]) / per,
            "max": float(v[n - 1]) / per, "mean": float(v.sum()) / n / per}
