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
"""
from __future__ import annotations

import dataclasses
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
                                     "(0: the winner's address)", "px")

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


class Tracker:
    """Stateful tracker: feed it filtered batches, get the latest ball position."""

    def __init__(self, window: int = 20, radius: int = 3, min_neighbours: int = 0,
                 centroid: int = 0, *, params: TrackerParams | None = None) -> None:
        """By its arguments, the paper's tracker (no gate, the winner's address); the camera
        node builds it from its dictionary (``params``), whose defaults add both."""
        self._params = params or TrackerParams(window=window, radius=radius,
                                               min_neighbours=min_neighbours, centroid=centroid)
        self._alloc()

    def _alloc(self) -> None:
        w = self._params.window
        self._bt = np.zeros(w, np.int64)
        self._bx = np.zeros(w, np.int64)
        self._by = np.zeros(w, np.int64)
        self._fill = 0

    @property
    def params(self) -> TrackerParams:
        return self._params

    def set_params(self, params: TrackerParams | None = None, **changes: int) -> TrackerParams:
        """Change parameters while running; a new window size drops the partial window."""
        new = params if params is not None else self._params
        if changes:
            new = new.replace(**changes)
        resize = new.window != self._params.window
        self._params = new
        if resize:
            self._alloc()
        return new

    def reset(self) -> None:
        self._fill = 0

    @property
    def pending(self) -> int:
        """Events waiting in the current, incomplete window."""
        return self._fill

    def positions(self, filtered: np.ndarray) -> np.ndarray:
        """All positions (POSITION_DTYPE) of the windows this batch completes."""
        ev = as_events(filtered)
        out = np.empty((self._fill + ev.shape[0]) // self._params.window, dtype=POSITION_DTYPE)
        p = self._params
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

