"""Tracker windows worked out by hand, plus batch continuity and parameter limits."""
from __future__ import annotations

import numpy as np
import pytest

from appliances.cn_camera.tracker import TRACKER_LIMITS, Position, Tracker, TrackerParams
from appliances.common.events import EVENT_DTYPE


def ev(xy: list[tuple[int, int]], t0: int = 0) -> np.ndarray:
    out = np.zeros(len(xy), dtype=EVENT_DTYPE)
    out["t"] = t0 + np.arange(len(xy)) * 10
    out["x"] = [p[0] for p in xy]
    out["y"] = [p[1] for p in xy]
    out["p"] = 1
    return out


def test_cluster_beats_scattered_noise():
    # 5 events in a 3×3 patch around (40, 40) (4 neighbours each), 15 isolated ones
    cluster = [(40, 40), (41, 40), (40, 41), (39, 39), (41, 41)]
    scatter = [(5 + 7 * i, 100 - 5 * i) for i in range(15)]
    window = scatter[:7] + cluster + scatter[7:]
    pos = Tracker(window=20, radius=2).update(ev(window))
    # every cluster member has the other 4 within radius 2; the latest of them, (41, 41), wins
    assert pos == Position(41, 41, 110, 4)


def test_tie_goes_to_the_latest_event():
    # two separate pairs: (10,10)+(11,10) and (90,90)+(90,91); all four have 1 neighbour
    window = [(10, 10), (90, 90), (11, 10), (90, 91)] + [(3 * i, 60) for i in range(16)]
    # the 16 filler events on y = 60 are 3 px apart: with radius 1 none has a neighbour
    pos = Tracker(window=20, radius=1).update(ev(window))
    assert (pos.x, pos.y, pos.t_us, pos.neighbours) == (90, 91, 30, 1)
    # swap the order of the pairs' second members: now (11, 10) is the latest tied one
    window = [(10, 10), (90, 90), (90, 91), (11, 10)] + [(3 * i, 60) for i in range(16)]
    pos = Tracker(window=20, radius=1).update(ev(window))
    assert (pos.x, pos.y, pos.t_us) == (11, 10, 30)


def test_no_neighbours_at_all_gives_the_last_event():
    window = [(6 * i, 6 * i) for i in range(20)]
    pos = Tracker(window=20, radius=2).update(ev(window))
    assert (pos.x, pos.y, pos.neighbours) == (114, 114, 0)


def test_radius_is_chebyshev():
    # (0,0) and (2,2) are 2 apart in Chebyshev distance (2.83 Euclidean)
    window = [(20, 20), (22, 22)] + [(60 + 5 * i, 5) for i in range(18)]
    pos = Tracker(window=20, radius=2).update(ev(window))
    assert (pos.x, pos.y, pos.neighbours) == (22, 22, 1)


def test_windows_are_consecutive_and_span_batches():
    rng = np.random.default_rng(3)
    stream = ev([tuple(p) for p in rng.integers(0, 30, size=(205, 2))])
    whole = Tracker(window=20, radius=3).positions(stream)
    assert len(whole) == 10
    t = Tracker(window=20, radius=3)
    parts = [t.positions(p) for p in np.split(stream, [7, 8, 50, 133, 199])]
    assert np.concatenate(parts).tolist() == whole.tolist()
    assert t.pending == 5
    assert t.update(stream[:14]) is None  # 19 pending, window not full
    assert t.update(stream[14:15]) is not None


def test_set_params_and_limits():
    t = Tracker(window=20, radius=3)
    t.positions(ev([(1, 1)] * 5))
    assert t.set_params(radius=1).radius == 1 and t.pending == 5  # same window: kept
    t.set_params(window=10)
    assert t.pending == 0 and len(t.positions(ev([(1, 1)] * 25))) == 2
    for name, lim in TRACKER_LIMITS.items():
        with pytest.raises(ValueError, match=name):
            TrackerParams(**{name: lim.max + 1})
    assert TRACKER_LIMITS["window"].min >= 2
    with pytest.raises(ValueError):
        Tracker(window=1)


def test_a_window_of_noise_gives_no_position_under_the_neighbour_gate():
    scatter = [(5 + 7 * i, 100 - 5 * i) for i in range(20)]  # no two within the radius
    assert Tracker(window=20, radius=2).update(ev(scatter)) is not None  # the paper's tracker
    assert Tracker(window=20, radius=2, min_neighbours=3).update(ev(scatter)) is None
    cluster = [(40 + i % 3, 40 + i // 3 % 3) for i in range(20)]
    pos = Tracker(window=20, radius=2, min_neighbours=3).update(ev(cluster))
    assert pos is not None and pos.neighbours >= 3


def test_the_centroid_puts_the_position_between_the_two_edges_of_the_ball():
    # a moving disc fires at its leading (x = 50) and trailing (x = 60) edge; centre x = 55
    edges = [(50, 40 + i % 4) for i in range(10)] + [(60, 40 + i % 4) for i in range(10)]
    paper = Tracker(window=20, radius=3).positions(ev(edges))
    mean = Tracker(window=20, radius=3, centroid=12).positions(ev(edges))
    assert paper["x"][0] in (50, 60) and paper["cx"][0] in (50.0, 60.0)  # an edge
    assert mean["cx"][0] == pytest.approx(55.0)
    assert mean["cy"][0] == pytest.approx(np.mean([p[1] for p in edges]))
    assert mean["x"][0] == paper["x"][0]  # the winner itself is unchanged
