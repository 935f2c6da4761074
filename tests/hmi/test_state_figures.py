"""The HMI's latency figures are the status files' figures (epl.dll.ring.order_stats ranks),
so the HMI and `eplcell latency` never show two p99s for the same samples."""
from __future__ import annotations

import numpy as np

from appliances.mn_panel.hmi.state import _pct_us
from epl.dll.ring import SampleRing


def test_the_hmi_shows_the_rings_own_ranks() -> None:
    rng = np.random.default_rng(3)
    ring = SampleRing(1024)
    values = rng.integers(50_000, 3_000_000, 700)  # ns
    for v in values:
        ring.append(int(v))
    got = _pct_us(ring.values())
    want = ring.summary()
    assert got == {"n": 700, "p50": round(want["p50"], 1), "p99": round(want["p99"], 1),
                   "max": round(want["max"], 1)}
    # the ranks, not an interpolation: p99 is a sample (np.percentile would fall between two)
    s = np.sort(values)
    assert got["p99"] == round(s[99 * 700 // 100] / 1000, 1)
    assert got["max"] == round(s[-1] / 1000, 1)


def test_no_samples_give_zeros() -> None:
    assert _pct_us(np.zeros(0, np.int64)) == {"n": 0, "p50": 0.0, "p99": 0.0, "max": 0.0}
