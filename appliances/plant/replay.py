"""A recorded sensor as the plant's event camera (`eplcell up --events-from REC`).

The plant keeps simulating the table and the robot, but the events it publishes on
``cell/plant/events`` come from a recording, in real time: each tick publishes the recorded events
that fall into it, their times moved onto the plant's clock (so every latency the cell measures
from their stamps holds). So a real sensor's data goes through the same bus, the camera CN's LDSI
and tracker, the POWERLINK cycle and the panel to the robot.

The camera CN has the plant's sensor (128×128). A recording from a larger sensor is binned: k×k
pixels become one, k = ceil(max(W, H) / 128), and the picture is centred; a smaller one is
centred as it is. At its end the recording starts again (after a gap of one tick), so a short
file keeps the robot busy. Labels are UNKNOWN (255): no truth comes with a recording; the
self-score's tracking error is then against the simulated ball, not the recorded object.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from appliances.common.events import EVENT_DTYPE, LABEL_DTYPE

UNKNOWN_LABEL = 255


@dataclass(frozen=True)
class SensorMap:
    """Recording pixel -> camera pixel: x' = x // k + dx, y' = y // k + dy."""

    k: int
    dx: int
    dy: int

    @classmethod
    def fit(cls, width: int, height: int, target: int = 128) -> "SensorMap":
        k = max(1, math.ceil(max(width, height) / target))
        return cls(k, (target - math.ceil(width / k)) // 2, (target - math.ceil(height / k)) // 2)


class EventReplay:
    """The recording's events per plant tick, on the plant's clock, looping."""

    def __init__(self, events: np.ndarray, width: int, height: int, target: int = 128,
                 loop_gap_us: int = 1000) -> None:
        if not len(events):
            raise ValueError("the recording has no events")
        self.map = SensorMap.fit(width, height, target)
        m = self.map
        ev = np.empty(len(events), EVENT_DTYPE)
        ev["x"] = events["x"] // m.k + m.dx
        ev["y"] = events["y"] // m.k + m.dy
        ev["p"] = events["p"]
        rel = events["t"].astype(np.int64) - int(events["t"][0])
        ev["t"] = rel
        self._ev = ev
        self._t = rel
        self.period_us = int(rel[-1]) + loop_gap_us
        self.loops = 0
        self.published = 0

    def between(self, t0_us: int, t1_us: int, base_us: int) -> np.ndarray:
        """Events with plant time in [t0_us, t1_us) (µs since the plant's start), stamped
        base_us + plant time (base_us: the plant's t0 in µs)."""
        out = []
        a = t0_us
        while a < t1_us:
            lap, r0 = divmod(a, self.period_us)
            r1 = min(r0 + (t1_us - a), self.period_us)
            i, j = np.searchsorted(self._t, [r0, r1])
            if j > i:
                part = self._ev[i:j].copy()
                part["t"] += base_us + lap * self.period_us
                out.append(part)
            self.loops = max(self.loops, lap)
            a += r1 - r0
        ev = np.concatenate(out) if out else np.empty(0, EVENT_DTYPE)
        self.published += len(ev)
        return ev

    @staticmethod
    def labels(n: int) -> np.ndarray:
        return np.full(n, UNKNOWN_LABEL, LABEL_DTYPE)


def load(path: str) -> tuple[EventReplay, dict]:
    """The replay of a recording file and what to say about it (RecordingError if unreadable)."""
    from appliances.common.recordings import read_events

    events, reader = read_events(path)
    w, h = reader.width or 128, reader.height or 128
    rep = EventReplay(events, w, h)
    info = {"path": str(path), "events": int(len(events)), "sensor": [w, h],
            "bin": rep.map.k, "offset": [rep.map.dx, rep.map.dy],
            "length_s": rep.period_us / 1e6, "skips": dict(reader.skips)}
    return rep, info
