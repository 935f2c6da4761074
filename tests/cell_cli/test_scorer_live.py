"""The scorer's live figure: the tracking error over the last second of the plant's truth."""
from __future__ import annotations

import threading

import numpy as np

from appliances.common import bus
from eplcell.scorer import Scorer


def truth(n: int, t0_ns: int, err_mm: float) -> np.ndarray:
    tr = np.zeros(n, bus.TRUTH_DTYPE)
    tr["t_ns"] = t0_ns + np.arange(n) * 1_000_000
    tr["ball_x_mm"], tr["ball_y_mm"] = 100.0, 100.0
    tr["tcp_x_mm"], tr["tcp_y_mm"] = 100.0 + err_mm, 100.0
    return tr


def test_live_error_covers_the_last_second_only():
    sc = Scorer.__new__(Scorer)  # no zenoh: only the bookkeeping is under test
    sc._lock = threading.Lock()
    sc.truth = []
    assert sc.live() == {}
    sc.truth = [truth(500, 0, 50.0), truth(700, 500_000_000, 50.0), truth(300, 1_200_000_000, 3.0),
                truth(700, 1_500_000_000, 4.0)]
    live = sc.live()
    # the last 1000 records: 300 at 3 mm, 700 at 4 mm
    assert live["error_now_mm"] == 4.0 and live["t_ns"] == 1_500_000_000 + 699_000_000
    assert abs(live["error_rms_mm"] - np.sqrt((300 * 9 + 700 * 16) / 1000)) < 1e-5  # float32
    nan = truth(1000, 3_000_000_000, 0.0)
    nan["tcp_x_mm"] = np.nan  # the robot not yet reported: no figure rather than a wrong one
    sc.truth = [nan]
    assert sc.live() == {}
