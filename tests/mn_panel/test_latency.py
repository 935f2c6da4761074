"""The panel's latency rings: summaries equal a plain sort and histogram of the samples they
cover; the live status covers the newest LIVE_WINDOW, a run's last status the whole ring."""
from __future__ import annotations

import numpy as np
import pytest

from appliances.mn_panel.latency import HIST_EDGES_US, LIVE_WINDOW, RING, LatencyRecorder


def _recorder(sensor_ns: list[int]) -> LatencyRecorder:
    r = LatencyRecorder(clock=lambda: 0)
    for i, s in enumerate(sensor_ns):
        r.pending(0, 0 if i % 3 == 0 else 5)  # every third sample has no arrival time
        r.sent(int(s))
    return r


def _reference(values_ns) -> dict:
    v = sorted(int(x) for x in values_ns)
    n = len(v)
    return {"n": n, "p50": v[n // 2] / 1000, "p99": v[min(n - 1, int(n * 0.99))] / 1000,
            "max": v[-1] / 1000, "mean": pytest.approx(sum(v) / n / 1000)}


def _reference_hist(values_ns) -> list[int]:
    us = np.clip(np.asarray(values_ns, dtype=np.float64) / 1000, HIST_EDGES_US[0],
                 HIST_EDGES_US[-1])
    return np.histogram(us, HIST_EDGES_US)[0].tolist()


@pytest.mark.parametrize("count", [1, 100, LIVE_WINDOW + 7, RING + 5000])
def test_summaries_equal_a_sort_of_the_samples_they_cover(count) -> None:
    rng = np.random.default_rng(count)
    # µs to 20 s, and values on and beyond the histogram's edges
    values = list(rng.integers(1_000, 20_000_000_000, count))
    values[: min(count, 4)] = [1, 10_000, 10_000_000_000, 10**13][: min(count, 4)]
    r = _recorder(values)
    for final, covered in ((False, min(count, LIVE_WINDOW)), (True, min(count, RING))):
        st = r.stats(final)
        newest = values[count - covered:]
        assert st["samples"] == count
        assert st["sensor_to_preq_us"] == _reference(newest)
        assert st["sensor_to_preq_hist"]["counts"] == _reference_hist(newest)
        assert st["sensor_to_preq_hist"]["edges_us"] == list(HIST_EDGES_US)
        with_arrival = [i for i in range(count - covered, count) if i % 3]
        if with_arrival:
            assert st["arrival_to_preq_us"]["n"] == len(with_arrival)
        else:
            assert st["arrival_to_preq_us"]["n"] == 0


def test_an_empty_recorder_summarises_to_zeros() -> None:
    st = LatencyRecorder().stats()
    assert st["samples"] == 0 and st["sensor_to_preq_us"]["n"] == 0
    assert sum(st["sensor_to_preq_hist"]["counts"]) == 0


def test_a_runs_samples_are_saved_with_the_time_each_preq_left(tmp_path) -> None:
    clock = iter(range(10_000, 10_000_000, 1000))
    rec = LatencyRecorder(clock=lambda: next(clock))
    for k in range(5):
        rec.pending(stamp_ns=100 * k, arrival_ns=0 if k == 2 else 50 * k)
        rec.sent(20_000 + 1000 * k)
    path = tmp_path / "mn_panel.latency.npz"
    rec.save(str(path))
    d = np.load(path)
    assert d["t_ns"].tolist() == [20_000 + 1000 * k for k in range(5)]
    assert d["sensor_ns"].tolist() == [20_000 + 1000 * k - 100 * k for k in range(5)]
    assert d["arrival_ns"][2] == -1 and d["arrival_ns"][1] == 21_000 - 50
