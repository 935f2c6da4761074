"""The summary every figure of the report gets: p50, p99, max, mean (and n, min)."""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Summary:
    """Distribution of one figure, in the unit its name says (µs throughout the report).

    Percentiles are numpy's default (linear interpolation between order statistics), the same
    as Wireshark's IO graphs users compare against; all None when there are no samples.
    """

    n: int
    p50: float | None = None
    p99: float | None = None
    max: float | None = None
    mean: float | None = None
    min: float | None = None

    @classmethod
    def of(cls, values: np.ndarray) -> "Summary":
        v = np.asarray(values, dtype=np.float64)
        if v.size == 0:
            return cls(0)
        p50, p99 = np.percentile(v, [50, 99])
        return cls(int(v.size), float(p50), float(p99), float(v.max()), float(v.mean()),
                   float(v.min()))

    def to_json(self) -> dict:
        return asdict(self)
