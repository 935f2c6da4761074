"""Ball tracker on LDSI output (paper, section V-A).

Filtered events are taken `window` (20) at a time, in arrival order, in consecutive windows that
do not overlap. For each event of a window, count the *other* events of the window within the
neighbourhood; the event with the most neighbours wins, the latest one on a tie; its address is
the ball position. Choices where the paper leaves one:

- The neighbourhood is a square: Chebyshev distance ≤ `radius` px (as LDSI's DL), cheap in an
  FPGA and free of square roots.
- The position's time is the winning event's own timestamp (the sensor data it came from), so
  latency can be measured from it end to end.
- A partial window waits for the next batch; `set_params` with a new window size and `reset()`
  drop it.

Two additions of ours, each with a value that turns it off and gives the paper's tracker:

- `min_neighbours`: a window whose winner has fewer neighbours is no ball, only noise the filter
  let through (a static ball makes no events at all), and gives no position (0: every window).
- `centroid`: the position is the mean address of the window's events within this Chebyshev
  distance of the winner (0: the winner's own address). The winner sits on an edge of the ball
  (a moving disc fires at its leading and trailing edges), one radius (~6 px, ~19 mm on the
  table) off its centre; the mean over both edges is within ~2 px of it (docs/bench_ldsi.md).

The fresh mode (`mode` = 1, the node's default since `eplcell compare` showed it better in the
cell; 0 is the paper's windows above): the position is a function of fresh events, because a
window that waits for 20 events waits tens of ms for a slow ball (the latency tail the paper's
tracker has):

- a sliding window: the newest `window` filtered events, and of those only the ones at most
  `max_age_us` older than the newest (bounded in count and in time); it is evaluated after each
  batch (and every EVAL_US of event time within a long batch), not once per `window` events;
- winner and gate as above, over the window; the cluster is the window's events within
  `centroid` px of the winner (with a circle fit at least the ball's diameter + 3 px, so both
  rims are in), each weighted by its age, exp(−age / `recency_us`) (0: equal);
- sub-pixel: a circle of the ball's radius (`ball_radius16`, 1/16 px; 0: the weighted centroid)
  fitted to the cluster, the edge events of the ball: a moving disc fires on its rim, and one
  arc of it (the other side of the ball slower than the filter lets through, or at the sensor's
  border) puts a centroid up to a radius off, where the fitted centre is not;
- still and slow ball: the fit runs from two seeds, the cluster's mean and the previous
  estimate (when near, however old: a ball does not jump), and the prior-seeded fit wins
  unless the other fits clearly better (PRIOR_RES_FACTOR, PRIOR_RES_SLACK): the last events
  before the ball stops, and the first of a ball that creeps off again, are often one short
  arc or a chord of two or three events, which a circle fits on either side (a chord: on its
  perpendicular, either way) with a residual below the events' own scatter; seeded from where
  the trajectory brought the ball the fit finds the centre on the right side, and that estimate
  is held (a still ball makes no events, so no later window replaces it). The side is never
  taken from the sensor's border: a rule that took the side whose far rim would lie on the
  outer ring put the slow ball's leading rim a diameter ahead, even past the sensor's edge
  (docs/bench_ldsi.md, "The chord and the border");
- speed limit: an estimate farther from the previous one than a ball at `max_speed_px_s` can
  roll in the time between them (plus STEP_SLACK_PX) is not taken: the last one stands. A ball
  that bounces off a wall as it stops leaves its last few events on one arc, with the recency
  weights all on them, and the fit on the far side would hold it a radius off
  (docs/bench_ldsi.md, "Still ball: the seed and the speed limit"). A rejected estimate does
  not refresh the previous one's stamp, so the limit grows with the time since, and a track
  that is truly elsewhere is taken up;
- the stamp is the time of the newest event of the cluster: the estimate is the ball's position
  then (its error against the truth at that time is what `eplcell bench tracker` measures);
- the slowing ball (`raw_min_neighbours`): LDSI passes almost none of the events of a ball
  slower than ~30 mm/s (at the high-speed stop, 2 of the ~90 within 9 px in its last 100 ms:
  a pixel's few events per edge come too far apart for its dendrites), so the last estimate
  is up to a pixel short of where the ball comes to rest. Near the last estimate those
  events are the ball's (the noise there is ~7 per 100 ms), so a second fresh tracker takes
  the hot-pixel-masked events within RAW_ROI_PX of it, with a gate of `raw_min_neighbours`;
  once LDSI has given no estimate for RAW_QUIET_US, its estimate is taken if it lies within
  RAW_REACH_PX of the last one (a ball LDSI lost at ~10 px/s rolls out ~0.9 px at the table's
  deceleration): anchored there, the noise of a still ball cannot walk it off
  (docs/bench_ldsi.md, "The slowing ball"). Its window is RAW_WINDOW events, equally
  weighted: a ball that slow moves less than half a pixel in the window's 50 ms, so every
  event in it is the ball at one place, and the newest few alone scatter by a pixel (the
  position held when the ball stops is this tracker's; docs/bench_ldsi.md, "What is left of
  the still error, stop by stop").
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Mapping, Optional

import numba
import numpy as np

from appliances.cn_camera.ldsi import ParamLimit, as_events, check_limits, param, param_limits

#: one row per completed window: the winner's time and address, and its neighbour count
#: (and the centroid cx, cy, in px, the position reported when `centroid` > 0)
POSITION_DTYPE = np.dtype([("t", "<i8"), ("x", "<i2"), ("y", "<i2"), ("neighbours", "<i2"),
                           ("cx", "<f4"), ("cy", "<f4")])


@dataclass(frozen=True)
class TrackerParams:
    """Tracker parameters (become OD entries on the CN, like LdsiParams)."""

    window: int = param(20, 2, 255, "filtered events per position estimate")
    radius: int = param(3, 0, 15, "neighbourhood counted around each event (Chebyshev)", "px")
    min_neighbours: int = param(3, 0, 254, "fewest neighbours of a winner that gives a position")
    centroid: int = param(12, 0, 63, "position = mean of the events this near the winner "
                                     "(0: the winner's address; fresh mode with a circle: at "
                                     "least the ball's diameter + 3)", "px")
    # 1 since `eplcell compare --trackers fresh,paper` (docs/BENCHMARKS.md, "Event path"): the
    # fresh tracker had the lower latency, moving and still-ball error at every speed
    mode: int = param(1, 0, 1, "0: the paper's consecutive windows; 1: fresh events (sliding, "
                               "bounded in time, circle fit)")
    max_age_us: int = param(50_000, 1_000, 10_000_000, "fresh mode: oldest event in the window, "
                                                       "relative to the newest", "us")
    recency_us: int = param(5_000, 0, 10_000_000, "fresh mode: weight exp(-age/this) per event "
                                                  "(0: equal weights)", "us")
    # 102 = 6.375 px: the ring the plant's ball events lie on (LDSI's output and the unfiltered
    # events alike, 6.38-6.42 px from the true centre, a moving ball; the ball's equator 20 mm
    # above the table, nearer the camera than its footprint); docs/bench_ldsi.md, "The fit's
    # radius, measured"
    ball_radius16: int = param(102, 0, 255, "fresh mode: ball radius on the sensor for the circle "
                                            "fit (0: weighted centroid)", "1/16 px")
    # 500 px/s is 1.55 m/s on the plant's table (3.1 mm/px), above its fastest ball (1.0 m/s)
    max_speed_px_s: int = param(500, 0, 65_535, "fresh mode: an estimate farther from the last "
                                                "than a ball this fast can roll is not taken "
                                                "(0: no limit)", "px/s")
    raw_min_neighbours: int = param(15, 0, 254, "fresh mode: once LDSI passes none of a slowing "
                                                "ball's events, estimates from the unfiltered "
                                                "events near it, this many neighbours for a "
                                                "winner (0: off)")

    def __post_init__(self) -> None:
        check_limits(self)

    def replace(self, **changes: int) -> "TrackerParams":
        unknown = set(changes) - set(TRACKER_LIMITS)
        if unknown:
            raise ValueError(f"unknown tracker parameter(s): {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **changes)


TRACKER_LIMITS: Mapping[str, ParamLimit] = param_limits(TrackerParams)


@dataclass(frozen=True)
class Position:
    """Ball position in sensor pixels, stamped with the time of the event it came from."""

    x: int
    y: int
    t_us: int
    neighbours: int


@numba.njit(cache=True)
def _track(ev, bt, bx, by, fill, radius, min_nb, centroid, out):
    """Append ev to the window buffer; write one winner per full window to out."""
    window = bt.shape[0]
    n_out = 0
    for i in range(ev.shape[0]):
        bt[fill] = ev[i].t
        bx[fill] = ev[i].x
        by[fill] = ev[i].y
        fill += 1
        if fill < window:
            continue
        best = -1
        winner = 0
        for a in range(window):
            count = 0
            for b in range(window):
                if a != b and abs(bx[a] - bx[b]) <= radius and abs(by[a] - by[b]) <= radius:
                    count += 1
            if count >= best:  # ">=": the latest wins a tie
                best = count
                winner = a
        fill = 0
        if best < min_nb:
            continue
        wx, wy = bx[winner], by[winner]
        sx = float(wx)
        sy = float(wy)
        k = 1
        if centroid > 0:  # the winner itself is in; add the others near it
            for b in range(window):
                if b != winner and abs(bx[b] - wx) <= centroid and abs(by[b] - wy) <= centroid:
                    sx += bx[b]
                    sy += by[b]
                    k += 1
        out[n_out].t = bt[winner]
        out[n_out].x = wx
        out[n_out].y = wy
        out[n_out].neighbours = best
        out[n_out].cx = sx / k
        out[n_out].cy = sy / k
        n_out += 1
    return fill, n_out


#: fresh mode: a batch longer than this (µs of event time) is evaluated every EVAL_US
EVAL_US = 1000
#: the fit seeded from the previous estimate wins unless the mean-seeded one's weighted mean
#: squared residual (px²) is below (its own − PRIOR_RES_SLACK) / PRIOR_RES_FACTOR; with one short
#: arc both are small and their order is noise. The slack is the rim events' own scatter (LDSI
#: passes a rim's events up to a pixel either side of it): a chord of two events fits a circle
#: on its perpendicular exactly (0 px²) and the true one at ~1 px² (eplcell bench tracker on
#: recordings of the cell; docs/bench_ldsi.md, "The chord and the border")
PRIOR_RES_FACTOR, PRIOR_RES_SLACK = 2.0, 1.0
#: fixed-point iterations of the circle fit (from a seed near one arc it needs 5-8)
FIT_ITERATIONS = 8
_NO_PRIOR = -(1 << 62)
#: px an estimate may move beyond what the speed limit allows (the fit's own scatter)
STEP_SLACK_PX = 1.5
#: the slowing ball: unfiltered events within this Chebyshev distance of the last estimate feed
#: the second tracker; its estimates count after this long without one from LDSI, and only
#: this near the last one
RAW_ROI_PX = 9
RAW_QUIET_US = 20_000
RAW_REACH_PX = 1.25
#: the slowing ball's window (its events equally weighted): twice the LDSI tracker's, about as
#: many unfiltered events as such a ball gives in 50 ms (~90 per 100 ms within RAW_ROI_PX)
RAW_WINDOW = 40


@numba.njit(cache=True)
def _fit_circle(rx, ry, cl, wt, nc, sw, fx, fy, r_px):
    """Centre of the circle of radius r_px through the cluster's events, from the seed (fx, fy):
    each rim event votes for the point one radius inwards from it, towards the current centre
    (fixed-point iteration); returns the centre and the weighted mean squared residual."""
    for _ in range(FIT_ITERATIONS):
        ax = 0.0
        ay = 0.0
        for a in range(nc):
            j = cl[a]
            dx = rx[j] - fx
            dy = ry[j] - fy
            d = max(np.sqrt(dx * dx + dy * dy), 1e-6)
            ax += wt[a] * (rx[j] - r_px * dx / d)
            ay += wt[a] * (ry[j] - r_px * dy / d)
        fx = ax / sw
        fy = ay / sw
    res = 0.0
    for a in range(nc):
        j = cl[a]
        r = np.sqrt((rx[j] - fx) ** 2 + (ry[j] - fy) ** 2) - r_px
        res += wt[a] * r * r
    return fx, fy, res / sw


#: fs slots (float state of the fresh mode): the last estimate
_F_CX, _F_CY = range(2)


@numba.njit(cache=True)
def _fresh_estimate(rt, rx, ry, head, count, radius, min_nb, cluster, max_age, recency,
                    r_px, max_speed, st, fs, out, n_out):
    """One estimate from the ring (oldest at head − count, newest at head − 1); returns n_out.
    st[0]: stamp of the last estimate (or _NO_PRIOR); fs: see _F_*."""
    size = rt.shape[0]
    newest = rt[(head - 1) % size]
    # the window: newest first, while within max_age of the newest
    m = 0
    idx = np.empty(size, np.int64)
    for k in range(count):
        j = (head - 1 - k) % size
        age = newest - rt[j]
        if age > max_age or age < 0:  # too old, or from before the sensor's time went back
            break
        idx[m] = j
        m += 1
    if m < 2:
        return n_out
    best = -1
    winner = 0
    for a in range(m - 1, -1, -1):  # oldest first, so ">=" lets the latest win a tie
        ja = idx[a]
        count_nb = 0
        for b in range(m):
            jb = idx[b]
            if ja != jb and abs(rx[ja] - rx[jb]) <= radius and abs(ry[ja] - ry[jb]) <= radius:
                count_nb += 1
        if count_nb >= best:
            best = count_nb
            winner = ja
    if best < min_nb:
        return n_out
    wx, wy = rx[winner], ry[winner]
    sw = 0.0
    sx = 0.0
    sy = 0.0
    stamp = rt[winner]
    cl = np.empty(m, np.int64)
    wt = np.empty(m, np.float64)
    nc = 0
    for a in range(m):
        j = idx[a]
        if abs(rx[j] - wx) <= cluster and abs(ry[j] - wy) <= cluster:
            w = 1.0 if recency <= 0 else np.exp(-(newest - rt[j]) / recency)
            cl[nc] = j
            wt[nc] = w
            nc += 1
            sw += w
            sx += w * rx[j]
            sy += w * ry[j]
            if rt[j] > stamp:
                stamp = rt[j]
    cx = sx / sw
    cy = sy / sw
    prior = st[0] != _NO_PRIOR
    # how far the ball can have gone since the last estimate (max_speed in px per µs)
    reach = STEP_SLACK_PX + max_speed * (newest - st[0]) if prior and max_speed > 0.0 else -1.0
    if r_px > 0.0 and nc >= 3:
        # seeds: the weighted mean, and the previous estimate when it is near, which wins
        # unless the other fits clearly better (a mirrored solution curves the other way)
        bx, by, res_mean = _fit_circle(rx, ry, cl, wt, nc, sw, cx, cy, r_px)
        if prior and abs(fs[_F_CX] - cx) <= cluster and abs(fs[_F_CY] - cy) <= cluster:
            px, py, res = _fit_circle(rx, ry, cl, wt, nc, sw, fs[_F_CX], fs[_F_CY], r_px)
            if res < PRIOR_RES_FACTOR * res_mean + PRIOR_RES_SLACK:
                bx, by = px, py
        if abs(bx - cx) <= cluster and abs(by - cy) <= cluster:  # else: not a disc, keep the mean
            cx, cy = bx, by
    if reach >= 0.0 and np.hypot(cx - fs[_F_CX], cy - fs[_F_CY]) > reach:
        return n_out  # farther than the ball can have rolled: the last estimate stands
    st[0] = stamp
    fs[_F_CX] = cx
    fs[_F_CY] = cy
    out[n_out].t = stamp
    out[n_out].x = wx
    out[n_out].y = wy
    out[n_out].neighbours = best
    out[n_out].cx = cx
    out[n_out].cy = cy
    return n_out + 1


@numba.njit(cache=True, inline="always")
def _ring_push(rt, rx, ry, head, count, e):
    """Put event ``e`` at the ring's head; returns the new head and count."""
    rt[head] = e.t
    rx[head] = e.x
    ry[head] = e.y
    size = rt.shape[0]
    return (head + 1) % size, min(count + 1, size)


@numba.njit(cache=True)
def _track_fresh(ev, rt, rx, ry, st, fs, radius, min_nb, cluster, max_age, recency, r_px,
                 max_speed, out):
    """Fresh mode over one batch: the ring takes every event; an estimate after the batch's
    last event and whenever EVAL_US of event time passed since the last one.
    st: [ring head, ring count, time of the last evaluation, stamp of the last estimate];
    fs: see _F_*."""
    head = st[0]
    count = st[1]
    n_out = 0
    prior = st[3:4]
    n = ev.shape[0]
    for i in range(n):
        head, count = _ring_push(rt, rx, ry, head, count, ev[i])
        t = ev[i].t
        if i == n - 1 or t - st[2] >= EVAL_US:
            st[2] = t
            n_out = _fresh_estimate(rt, rx, ry, head, count, radius, min_nb, cluster,
                                    max_age, recency, r_px, max_speed, prior, fs, out, n_out)
    st[0] = head
    st[1] = count
    return n_out


@numba.njit(cache=True)
def _ring_take_near(ev, rt, rx, ry, st, ax, ay, roi):
    """Append the events within ``roi`` px (Chebyshev) of (ax, ay) to a fresh-mode ring
    without estimating (st: [ring head, ring count, ...], as _track_fresh keeps it)."""
    head = st[0]
    count = st[1]
    for i in range(ev.shape[0]):
        if abs(ev[i].x - ax) <= roi and abs(ev[i].y - ay) <= roi:
            head, count = _ring_push(rt, rx, ry, head, count, ev[i])
    st[0] = head
    st[1] = count


def _raw_params(p: TrackerParams) -> TrackerParams:
    """The slowing ball's tracker: the fresh tracker's parameters with its own gate, window
    and equal weights."""
    return p.replace(min_neighbours=p.raw_min_neighbours, raw_min_neighbours=0,
                     window=RAW_WINDOW, recency_us=0)


class Tracker:
    """Stateful tracker: feed it filtered batches, get the latest ball position."""

    def __init__(self, window: int = 20, radius: int = 3, min_neighbours: int = 0,
                 centroid: int = 0, *, params: TrackerParams | None = None) -> None:
        """By its arguments, the paper's tracker (its windows, no gate, the winner's address);
        the camera node builds it from its dictionary (``params``), whose defaults add the gate
        and the centroid (and Tracker_Mode_U8 = 1 the fresh mode)."""
        self._params = params or TrackerParams(window=window, radius=radius,
                                               min_neighbours=min_neighbours, centroid=centroid,
                                               mode=0)
        self._alloc()

    def _alloc(self) -> None:
        w = self._params.window
        self._bt = np.zeros(w, np.int64)
        self._bx = np.zeros(w, np.int64)
        self._by = np.zeros(w, np.int64)
        self._fill = 0
        # fresh mode: ring head, count, last evaluation, last stamp; _F_* (estimate, motion)
        self._st = np.array([0, 0, _NO_PRIOR, _NO_PRIOR], np.int64)
        self._fs = np.zeros(2, np.float64)
        self._anchor: tuple[int, float, float] | None = None  # the last estimate from LDSI
        p = self._params
        #: fresh mode: the slowing ball's tracker
        self._raw = (Tracker(params=_raw_params(p))
                     if p.mode == 1 and p.raw_min_neighbours else None)

    @property
    def params(self) -> TrackerParams:
        return self._params

    def set_params(self, params: TrackerParams | None = None, **changes: int) -> TrackerParams:
        """Change parameters while running; a new window size or mode drops the window."""
        new = params if params is not None else self._params
        if changes:
            new = new.replace(**changes)
        resize = (new.window != self._params.window or new.mode != self._params.mode
                  or (new.raw_min_neighbours == 0) != (self._params.raw_min_neighbours == 0))
        self._params = new
        if resize:
            self._alloc()
        elif self._raw is not None:
            self._raw.set_params(_raw_params(new))
        return new

    def reset(self) -> None:
        self._fill = 0
        self._st[:] = (0, 0, _NO_PRIOR, _NO_PRIOR)
        self._fs[:] = 0.0
        self._anchor = None
        if self._raw is not None:
            self._raw.reset()

    @property
    def fresh(self) -> bool:
        return self._params.mode == 1

    @property
    def subpixel(self) -> bool:
        """Whether cx, cy (not the winner's x, y) are the position."""
        return self._params.mode == 1 or self._params.centroid > 0

    @property
    def pending(self) -> int:
        """Events waiting in the current, incomplete window (paper mode; 0 in fresh mode)."""
        return 0 if self.fresh else self._fill

    def positions(self, filtered: np.ndarray, raw: np.ndarray | None = None) -> np.ndarray:
        """All positions (POSITION_DTYPE) this batch gives: the windows it completes (paper
        mode), or one estimate per EVAL_US of its event time and one at its end (fresh).
        ``raw``: the same batch before LDSI (after the hot-pixel mask), for the slowing ball
        (fresh mode, see the module's docstring)."""
        pos = self._positions(filtered)
        if self._raw is None or raw is None:
            return pos
        if len(pos):
            self._anchor = (int(pos["t"][-1]), float(pos["cx"][-1]), float(pos["cy"][-1]))
        a = self._anchor
        raw = as_events(raw)
        if a is None or not raw.shape[0]:
            return pos
        r = self._raw
        if len(pos) or int(raw["t"][-1]) - a[0] < RAW_QUIET_US:  # LDSI sees it: only listen
            _ring_take_near(raw, r._bt, r._bx, r._by, r._st, a[1], a[2], RAW_ROI_PX)
            return pos
        near = raw[(np.abs(raw["x"] - a[1]) <= RAW_ROI_PX)
                   & (np.abs(raw["y"] - a[2]) <= RAW_ROI_PX)]
        q = r._positions(near) if near.shape[0] else near[:0]
        if not len(q) or math.hypot(float(q["cx"][-1]) - a[1],
                                    float(q["cy"][-1]) - a[2]) > RAW_REACH_PX:
            return pos
        return q[-1:]

    def _positions(self, filtered: np.ndarray) -> np.ndarray:
        ev = as_events(filtered)
        p = self._params
        if p.mode == 1:
            if not ev.shape[0]:
                return np.empty(0, dtype=POSITION_DTYPE)
            t = ev["t"]
            span = int(t[-1]) - int(t[0])
            out = np.empty(span // EVAL_US + 2, dtype=POSITION_DTYPE)
            r_px = p.ball_radius16 / 16.0
            cluster = max(p.centroid, math.ceil(2 * r_px) + 3) if r_px > 0 else p.centroid
            n = _track_fresh(ev, self._bt, self._bx, self._by, self._st, self._fs, p.radius,
                             p.min_neighbours, cluster, p.max_age_us, float(p.recency_us),
                             r_px, p.max_speed_px_s / 1e6, out)  # px/s -> px/µs
            return out[:n]
        out = np.empty((self._fill + ev.shape[0]) // p.window, dtype=POSITION_DTYPE)
        self._fill, n = _track(ev, self._bt, self._bx, self._by, self._fill,
                               p.radius, p.min_neighbours, p.centroid, out)
        return out[:n]

    def update(self, filtered: np.ndarray) -> Optional[Position]:
        """Feed one batch; the position of the last window it completed, or None."""
        pos = self.positions(filtered)
        if pos.shape[0] == 0:
            return None
        last = pos[-1]
        return Position(int(last["x"]), int(last["y"]), int(last["t"]), int(last["neighbours"]))
