"""Tracker windows worked out by hand, plus batch continuity and parameter limits."""
from __future__ import annotations

import numpy as np
import pytest

from appliances.cn_camera.tracker import (RAW_REACH_PX, TRACKER_LIMITS, Position, Tracker,
                                          TrackerParams)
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


# -- fresh mode ----------------------------------------------------------------------------------

def fresh(**changes) -> Tracker:
    return Tracker(params=TrackerParams().replace(mode=1, **changes))


def _spaced(pts, t0, dt):
    out = ev(pts, t0)
    out["t"] = t0 + np.arange(len(pts)) * dt
    return out


def rim(cx: float, cy: float, r: float, angles, t0: int, dt: int = 50) -> np.ndarray:
    """Events on the rim of a disc (pixel addresses, as a sensor gives them), dt µs apart."""
    pts = [(int(round(cx + r * np.cos(a))), int(round(cy + r * np.sin(a)))) for a in angles]
    return _spaced(pts, t0, dt)


def test_the_node_defaults_to_the_fresh_tracker_and_the_papers_stays_selectable():
    p = TrackerParams()  # the dictionary's defaults: fresh, since eplcell compare showed it better
    assert p.mode == 1 and p.ball_radius16 == 102 and p.min_neighbours == 3
    assert p.replace(mode=0).mode == 0  # Tracker_Mode_U8 = 0: the paper's windows
    assert Tracker().params.mode == 0  # by its arguments: the paper's tracker


def test_fresh_mode_gives_a_position_per_batch_stamped_by_its_newest_event():
    t = fresh()
    ring = rim(40.0, 50.0, 6.25, np.linspace(0, 2 * np.pi, 24, endpoint=False), 1_000, 20)
    pos = t.positions(ring[:8])
    assert len(pos) == 1 and pos["t"][0] == ring["t"][7]  # 8 events, not 20: no wait
    pos = t.positions(ring[8:])
    assert len(pos) == 1 and pos["t"][0] == ring["t"][-1]
    # the whole rim: the fitted circle's centre is the disc's, to a fraction of a pixel
    assert pos["cx"][0] == pytest.approx(40.0, abs=0.3)
    assert pos["cy"][0] == pytest.approx(50.0, abs=0.3)


def test_fresh_window_is_bounded_in_time():
    # no speed limit: the new cluster is farther than a ball could roll in the 100 ms
    t = fresh(max_age_us=5_000, ball_radius16=0, recency_us=0, max_speed_px_s=0)
    old = ev([(20 + i % 3, 20 + i // 3 % 3) for i in range(10)], t0=0)
    t.positions(old)
    new = ev([(80 + i % 3, 80 + i // 3 % 3) for i in range(5)], t0=100_000)
    pos = t.positions(new)
    # the old cluster is 100 ms older than the newest event: out of the window, not in the mean
    assert pos["cx"][0] == pytest.approx(np.mean(new["x"]))
    assert pos["cy"][0] == pytest.approx(np.mean(new["y"]))


def test_a_long_batch_gives_one_estimate_per_millisecond():
    stream = ev([(30 + i % 3, 30 + i // 3 % 3) for i in range(100)])
    stream["t"] = np.arange(100) * 100  # 10 ms of events
    pos = fresh().positions(stream)
    assert 9 <= len(pos) <= 11 and np.all(np.diff(pos["t"])[:-1] >= 1000)
    assert pos["t"][-1] == stream["t"][-1]  # and one at the batch's end


def test_one_arc_the_fit_finds_the_centre_a_centroid_misses():
    # only the trailing half of the rim (the other half beyond the sensor's border)
    arc = rim(10.0, 60.0, 6.25, np.linspace(-np.pi / 2, np.pi / 2, 13), 1_000)
    mean = fresh(ball_radius16=0).positions(arc)
    fit = fresh().positions(arc)
    assert abs(mean["cx"][0] - 10.0) > 3.0  # on the arc's side: a radius-ish off
    assert abs(fit["cx"][0] - 10.0) < 1.0 and abs(fit["cy"][0] - 60.0) < 1.0


def test_still_ball_the_previous_estimate_picks_the_side_of_a_straight_arc():
    t = fresh()
    # the whole ball seen at (30, 40) ...
    t.positions(rim(30.0, 40.0, 6.25, np.linspace(0, 2 * np.pi, 24, endpoint=False), 0, 20))
    # ... then it stops at (31, 40): only its left rim fires, a straight column at x = 25
    col = _spaced([(25, 37 + i % 7) for i in range(7)], 2_000, 100)
    pos = t.positions(col)
    assert 29.5 < pos["cx"][0] < 32.0  # the centre behind the column, not 25 - 6.25
    assert pos["cy"][0] == pytest.approx(40.0, abs=0.5)
    # a still ball makes no events: the estimate is held (no new position from an empty batch)
    assert len(t.positions(ev([]))) == 0


def test_a_short_arc_after_the_ball_stops_is_fitted_on_the_side_the_ball_came_from():
    # the whole ball seen at (118.5, 103), against a wall on its right (the sensor's x = 125)
    whole = rim(118.5, 103.0, 6.25, np.linspace(0, 2 * np.pi, 24, endpoint=False), 0, 20)
    # it bounces and stops: the last events are three on its left rim, 30 ms later, with the
    # recency weights all on them (a recorded case, the (380, 20) mm corner); a circle through
    # three points of a short arc fits on either side, and the fit seeded from the previous
    # estimate is taken (no speed limit needed here: it is off)
    arc = _spaced([(113, 104), (112, 103), (114, 103)], 30_000, 100)
    t = fresh(max_speed_px_s=0)
    t.positions(whole)
    held = t.positions(arc)
    assert len(held) >= 1
    assert np.all(np.hypot(held["cx"] - 118.5, held["cy"] - 103.0) < 1.5)


def test_the_previous_estimate_seeds_the_fit_however_old_it_is():
    # a ball seen whole at (9, 23), near the sensor's left edge, then still for 0.4 s; it creeps
    # off again and its right rim fires first, four events on a short arc (a recorded case, the
    # (20, 280) mm corner, where the seed was 0.39 s old and a 0.2 s age limit dropped it)
    whole = rim(9.0, 23.0, 6.25, np.linspace(0, 2 * np.pi, 24, endpoint=False), 0, 20)
    arc = _spaced([(15, 23), (14, 23), (16, 24), (15, 21)], 400_000, 300)
    seeded = fresh()
    seeded.positions(whole)
    pos = seeded.positions(arc)
    assert len(pos) == 1 and np.hypot(pos["cx"][0] - 9.0, pos["cy"][0] - 23.0) < 1.0
    # without a previous estimate the same arc fits a circle on its far side
    alone = fresh().positions(arc)
    assert np.hypot(alone["cx"][0] - 9.0, alone["cy"][0] - 23.0) > 6.0


def test_a_chord_of_a_slow_ball_is_fitted_on_the_side_the_ball_came_from():
    # a recorded case (the cell at high speed, 21.8 s): the ball rolls at 21 mm/s near the
    # right wall, last seen whole at (113.5, 103.5) 76 ms before; the window then holds four
    # events of its trailing rim, the newest two a horizontal pair 2 px apart. A circle through
    # the pair fits exactly with its centre on their perpendicular (6 px below), the true one
    # at ~1 px² (the rim events' own scatter): the previous estimate's side must win
    whole = rim(113.5, 103.5, 6.25, np.linspace(0, 2 * np.pi, 24, endpoint=False), 0, 20)
    chord = ev([(107, 103), (107, 104), (106, 103), (108, 103)], t0=64_000)
    chord["t"] = [64_000, 68_600, 76_600, 76_600]
    t = fresh()
    t.positions(whole)
    pos = t.positions(chord)
    assert len(pos) == 1
    assert np.hypot(pos["cx"][0] - 113.6, pos["cy"][0] - 103.2) < 1.5  # 9 px off before


def test_the_side_of_an_arc_is_not_taken_from_the_sensors_border():
    # a recorded case (an offline recording at low speed, 3.49 s): a slow ball (~30 mm/s) 11 px
    # from the sensor's right edge, last estimated at (115.6, 102.5) 0.4 s before; both
    # its rims fire, the newest three events on the right one. The right rim's mirror circle
    # (centre at x = 128, off the sensor) has its far rim beyond the border, where nothing
    # fires; a border rule that took that side put the ball a diameter ahead, where it never was
    arc = ev([(109, 104), (109, 103), (122, 103), (122, 104), (121, 103), (123, 103)], t0=0)
    arc["t"] = np.array([0, 3_250, 19_490, 27_760, 29_540, 29_540]) + 400_000
    t = fresh()
    t.positions(rim(115.6, 102.5, 6.25, np.linspace(0, 2 * np.pi, 24, endpoint=False), 0, 20))
    pos = t.positions(arc)
    assert len(pos) >= 1
    assert np.all(np.hypot(pos["cx"] - 115.8, pos["cy"] - 103.1) < 1.5)  # 12 px off before


def test_an_arc_that_curves_the_other_way_does_not_move_the_ball_faster_than_it_rolls():
    whole = rim(118.5, 103.0, 6.25, np.linspace(0, 2 * np.pi, 24, endpoint=False), 0, 20)
    # 1.5 ms later a third of the rim of a disc 9 px off (the events of a bounce, all the weight
    # on them): it curves clearly away and fits far better than any circle on the near side
    arc = rim(112.0, 97.0, 6.25, np.radians(np.linspace(0, 120, 16)), 2_000, 20)
    free = fresh(recency_us=500, max_speed_px_s=0)
    free.positions(whole)
    moved = free.positions(arc)[-1]
    assert np.hypot(moved["cx"] - 118.5, moved["cy"] - 103.0) > 6.0  # 9 px in 2.3 ms
    limited = fresh(recency_us=500)  # the node's default limit: 500 px/s, + 1.5 px
    limited.positions(whole)
    pos = limited.positions(arc)
    # the first arc event still leaves the rim most of the weight; the jump after it is beyond
    # 1.5 + 0.5 px/ms × 0.3 ms and is not taken: the last estimate stands
    assert len(pos) == 1
    assert np.hypot(pos["cx"][0] - 118.5, pos["cy"][0] - 103.0) < 1.5


def test_an_estimate_beyond_the_speed_limit_is_not_taken_until_the_limit_has_grown():
    t = fresh(ball_radius16=0, recency_us=0, max_age_us=5_000)
    t.positions(ev([(40 + i % 3, 40 + i // 3 % 3) for i in range(9)], t0=0))
    # 20 px away 10 ms later: 20 px in 0.01 s is 2,000 px/s, four times the limit
    far = t.positions(ev([(60 + i % 3, 40 + i // 3 % 3) for i in range(9)], t0=10_000))
    assert len(far) == 0
    # the rejected estimate did not refresh the last one's stamp: 40 ms after it the limit
    # (1.5 + 500 px/s × 40 ms = 21.5 px) covers the jump and the new cluster is taken
    back = t.positions(ev([(60 + i % 3, 40 + i // 3 % 3) for i in range(9)], t0=40_000))
    assert len(back) == 1 and back["cx"][0] == pytest.approx(61.0)


def test_fresh_gate_and_reset():
    t = fresh()
    scatter = ev([(5 + 9 * i, 100 - 7 * i) for i in range(12)])
    assert len(t.positions(scatter)) == 0  # noise: no winner with 3 neighbours
    t.positions(ev([(40 + i % 3, 40 + i // 3 % 3) for i in range(9)], t0=10_000))
    t.reset()
    assert t.pending == 0 and t._st[3] < 0  # no previous estimate after a reset
    t.set_params(mode=0)
    assert t.params.mode == 0 and t.pending == 0


def _arcs(cx: float, cy: float, t0: int, n: int = 12) -> np.ndarray:
    """A slowly rolling ball's unfiltered events: its leading and trailing rims (±0.5 rad)."""
    a = np.linspace(-0.5, 0.5, n)
    return rim(cx, cy, 6.25, np.r_[a, a + np.pi], t0, 20)


def _lose_the_ball(t: Tracker, quiet_raw) -> list[np.ndarray]:
    """10 ms in which LDSI passes the ball's rim (at x = 40.0), then 60 ms in which it passes
    nothing and the unfiltered batches are quiet_raw(t0); returns what the quiet batches gave."""
    for k in range(10):
        angles = np.linspace(0, 2 * np.pi, 24, endpoint=False) + k
        ring = rim(40.0, 60.0, 6.25, angles, k * 1000, 40)
        assert len(t.positions(ring, ring)) == 1
    none = np.zeros(0, dtype=EVENT_DTYPE)
    return [t.positions(none, quiet_raw(k * 1000)) for k in range(10, 70)]


def test_once_ldsi_passes_nothing_the_unfiltered_events_near_the_ball_move_it():
    t = fresh(window=40, max_speed_px_s=0)
    out = _lose_the_ball(t, lambda t0: _arcs(40.6, 60.0, t0))
    got = [p for p in out if len(p)]
    # nothing while LDSI may only be pausing (20 ms), then estimates from the raw events
    assert not any(len(p) for p in out[:10]) and got
    assert got[-1]["cx"][0] == pytest.approx(40.6, abs=0.25)  # the ball crept 0.6 px on
    assert got[-1]["cy"][0] == pytest.approx(60.0, abs=0.25)
    assert got[-1]["neighbours"][0] >= 10


def test_the_newest_few_unfiltered_events_of_a_slow_ball_do_not_decide_where_it_is():
    # the raw events of a ball at (40.4, 60) scatter about its rim by a pixel; in the last
    # batch the newest four all lie a pixel outside its leading rim. Weighted by recency those
    # four would pull the estimate ~1 px ahead; the slowing ball's window weighs its 40 alike
    def raw(t0):
        ev_ = _arcs(40.4, 60.0, t0, n=3)
        if t0 == 69_000:
            ev_ = np.concatenate([ev_, _spaced([(48, 59), (48, 60), (48, 61), (48, 62)],
                                               t0 + 200, 10)])
        return ev_

    got = [p for p in _lose_the_ball(fresh(window=40, max_speed_px_s=0), raw) if len(p)]
    assert got and got[-1]["t"][0] == 69_230  # the estimate after the four
    assert got[-1]["cx"][0] == pytest.approx(40.4, abs=0.3)
    assert got[-1]["cy"][0] == pytest.approx(60.0, abs=0.3)


def test_the_unfiltered_events_are_taken_only_near_the_last_estimate_and_when_dense():
    rng = np.random.default_rng(5)

    def noise(t0):  # a still ball: the sensor's noise within the 9 px around it, 1 per ms
        return _spaced([tuple(rng.integers(-9, 10, size=2) + (40, 60))], t0, 300)

    still = _lose_the_ball(fresh(window=40, max_speed_px_s=0), noise)
    # the ring's rim events of the last 50 ms (max_age_us) still place it near where it lies,
    # the noise among them moving it at most RAW_REACH_PX ...
    assert all(np.hypot(float(p["cx"][0]) - 40.0, float(p["cy"][0]) - 60.0) <= RAW_REACH_PX
               for p in still if len(p))
    # ... and once they have aged out, the noise around a still ball gives nothing
    assert not any(len(p) for p in still[52:])  # batches from 62 ms on
    # a ball 3 px on is farther than one LDSI lost at ~10 px/s rolls out: not taken
    far = _lose_the_ball(fresh(window=40, max_speed_px_s=0), lambda t0: _arcs(43.0, 60.0, t0))
    assert not any(len(p) for p in far)
    # Tracker_RawMinNeighbours_U8 = 0: LDSI's estimates alone, as before the entry
    off = _lose_the_ball(fresh(window=40, max_speed_px_s=0, raw_min_neighbours=0),
                         lambda t0: _arcs(40.6, 60.0, t0))
    assert not any(len(p) for p in off)


def test_events_from_before_the_sensors_time_went_back_leave_the_window():
    # a plant restarted with an earlier clock: the ring's newer-stamped events are not weighed
    # in (their weight exp(-age / recency) with a negative age overflowed to a NaN position)
    t = fresh(max_speed_px_s=0, min_neighbours=0)
    angles = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    t.positions(rim(40.0, 50.0, 6.25, angles, 10_000_000, 20))
    pos = t.positions(rim(80.0, 50.0, 6.25, angles[::2], 1_000, 20))  # 12: the ring keeps 8 old
    assert len(pos) == 1 and np.isfinite(pos["cx"][0])
    assert pos["cx"][0] == pytest.approx(80.0, abs=0.3)
