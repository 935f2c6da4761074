"""Hot-pixel mask in front of LDSI: learned once, then a per-event table lookup.

LDSI passes a pixel that fires on its own often enough (its Dlayer unit reaches TCE, and its own
Alayer unit gets ERCN from it), so a hot pixel (a defect firing at tens to hundreds of Hz) comes
through every preset. The tracker then wins on it whenever the ball is still: its repeated events
at one address are all each other's neighbours. Event cameras handle this before any filter:
the sensor's hot-pixel list (libcaer's and dv's hot-pixel filters learn it with the scene at
rest). This mask does the same on the node: for ``learn_ms`` after start it counts events per
pixel and lets them through; then every pixel that fired at ``min_hz`` or more, and alone
(ISOLATION times its neighbours' mean), is dropped: the ball may be rolling while it learns. It
stays over an NMT reset of the node (a calibration, like stored parameters); writing
HotPixel_LearnMs_U16 learns again.
"""
from __future__ import annotations

import numba
import numpy as np


#: a pixel is hot when it fired this many times more often than its 8 neighbours on average
ISOLATION = 8.0


@numba.njit(cache=True)
def _count(x, y, width, height, counts):
    for i in range(x.shape[0]):
        if 0 <= x[i] < width and 0 <= y[i] < height:
            counts[y[i] * width + x[i]] += 1


@numba.njit(cache=True)
def _keep(x, y, width, height, hot, keep):
    """keep[i] = event i is not from a hot pixel (LDSI counts and drops the outside ones);
    returns how many are dropped."""
    dropped = 0
    for i in range(x.shape[0]):
        k = not (0 <= x[i] < width and 0 <= y[i] < height and hot[y[i] * width + x[i]])
        keep[i] = k
        if not k:
            dropped += 1
    return dropped


class HotPixelMask:
    """Learn hot pixels for ``learn_ms`` of event time, then drop their events."""

    def __init__(self, width: int, height: int, learn_ms: int = 2000, min_hz: int = 10) -> None:
        self.width, self.height = width, height
        self.learn_ms, self.min_hz = int(learn_ms), int(min_hz)
        self.restart()

    def restart(self) -> None:
        self._counts = np.zeros(self.width * self.height, np.int64)
        self._hot = np.zeros(self.width * self.height, np.bool_)
        self._t0: int | None = None  # µs, first event seen while learning
        self.learning = self.learn_ms > 0
        self.masked = 0  # hot pixels found
        self.dropped = 0  # events dropped

    def __call__(self, events: np.ndarray) -> np.ndarray:
        """The events that are not from a hot pixel (all of them while learning)."""
        if not len(events):
            return events
        if self.learning:
            if self._t0 is None:
                self._t0 = int(events["t"][0])
            _count(events["x"], events["y"], self.width, self.height, self._counts)
            if int(events["t"][-1]) - self._t0 >= self.learn_ms * 1000:
                self._finish()
            return events
        if not self.masked:
            return events
        keep = np.empty(len(events), np.bool_)
        n = _keep(events["x"], events["y"], self.width, self.height, self._hot, keep)
        if n:
            self.dropped += n
            return events[keep]
        return events

    def _finish(self) -> None:
        limit = max(1.0, self.min_hz * self.learn_ms / 1000.0)
        c = self._counts.reshape(self.height, self.width).astype(np.float64)
        pad = np.pad(c, 1)
        around = sum(pad[1 + dy:1 + dy + self.height, 1 + dx:1 + dx + self.width]
                     for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx) / 8.0
        # a hot pixel fires alone: a ball (even a slow one, whose edge makes many events per
        # pixel) lights its neighbours as much as the pixel itself
        hot = (c >= limit) & (c >= ISOLATION * (around + 1.0))
        self._hot = hot.reshape(-1)
        self.masked = int(self._hot.sum())
        self.learning = False

    @property
    def hot_pixels(self) -> list[tuple[int, int]]:
        """(x, y) of every masked pixel."""
        return [(int(i % self.width), int(i // self.width)) for i in np.flatnonzero(self._hot)]
