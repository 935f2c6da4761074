"""Sensor-to-actuator latency as the panel sees it: sensor stamp -> the PReq carrying it leaves.

The control loop runs in the MN's on_process_data, at the end of a cycle; the drive's PReq
built from it leaves in the NEXT cycle, right after the SoC. So the loop only marks the sample
pending, and :class:`PreqStamper` (a thin wrapper round the MN's transport) takes
CLOCK_REALTIME at the moment the PReq to the drive is handed to the socket: that is the
latency's end, exact, not an estimate from the cycle grid. Two figures per used sample:

* ``sensor_to_preq``: the sensor stamp (event time / exposure start) -> PReq sent;
* ``arrival_to_preq``: when the sample reached the panel (the camera's PRes received, or the
  Modbus write accepted) -> PReq sent: the panel's own share.

Values go into preallocated rings (no allocation in the cycle); statistics are computed by the
side thread that writes the app status.
"""
from __future__ import annotations

from array import array
from typing import Any

import numpy as np

from epl.clock import now_ns
from epl.constants import MessageType
from epl.transport.base import Destination, Transport

RING = 1 << 15
_PREQ = int(MessageType.PREQ)
#: edges of the latency histogram in the app status, µs: 20 per decade from 10 µs to 10 s
#: (the self-score's picture draws it when there is no capture)
HIST_EDGES_US = tuple(round(10 * 10 ** (k / 20), 3) for k in range(121))


class LatencyRecorder:
    __slots__ = ("sensor", "arrival", "n", "_pending", "_stamp", "_arrival", "clock")

    def __init__(self, clock=now_ns) -> None:
        self.sensor = array("q", bytes(8 * RING))
        self.arrival = array("q", bytes(8 * RING))
        self.n = 0
        self._pending = False
        self._stamp = 0
        self._arrival = 0
        self.clock = clock

    def pending(self, stamp_ns: int, arrival_ns: int) -> None:
        """A new sample went into this cycle's PReq (called by the control loop)."""
        self._pending = True
        self._stamp = stamp_ns
        self._arrival = arrival_ns

    def sent(self, t_ns: int | None = None) -> None:
        """The PReq to the drive left now (called from the transport wrapper)."""
        if not self._pending:
            return
        t = self.clock() if t_ns is None else t_ns
        self._pending = False
        k = self.n & (RING - 1)
        self.sensor[k] = t - self._stamp
        self.arrival[k] = t - self._arrival if self._arrival else -1
        self.n += 1

    def arrays(self) -> tuple[int, np.ndarray, np.ndarray]:
        """(samples so far, sensor_to_preq, arrival_to_preq) ns: numpy views of the rings'
        filled part (any order, no copy; an arrival of -1: the sample had none)."""
        m = min(self.n, RING)
        return (self.n, np.frombuffer(self.sensor, dtype=np.int64)[:m],
                np.frombuffer(self.arrival, dtype=np.int64)[:m])

    def values(self) -> tuple[list[int], list[int]]:
        """(sensor_to_preq, arrival_to_preq) ns of the last up to RING samples (any order)."""
        m = min(self.n, RING)
        return list(self.sensor[:m]), [a for a in self.arrival[:m] if a >= 0]

    def stats(self) -> dict[str, Any]:
        s, a = self.values()
        return {"samples": self.n, "sensor_to_preq_us": stats_us(s),
                "arrival_to_preq_us": stats_us(a), "sensor_to_preq_hist": histogram_us(s)}


def stats_us(values: list[int]) -> dict[str, float]:
    if not values:
        return {"n": 0, "p50": 0.0, "p99": 0.0, "max": 0.0}
    v = sorted(values)
    return {"n": len(v), "p50": v[len(v) // 2] / 1000,
            "p99": v[min(len(v) - 1, int(len(v) * 0.99))] / 1000, "max": v[-1] / 1000}


def histogram_us(values: list[int]) -> dict[str, list]:
    """Counts of ns values in :data:`HIST_EDGES_US` (values outside go to the end bins)."""
    import numpy as np

    us = np.clip(np.asarray(values, dtype=np.float64) / 1000, HIST_EDGES_US[0],
                 HIST_EDGES_US[-1])
    counts, _ = np.histogram(us, HIST_EDGES_US)
    return {"edges_us": list(HIST_EDGES_US), "counts": counts.tolist()}


class PreqStamper:
    """The MN's transport, unchanged, except that a PReq to ``node`` marks the recorder."""

    def __init__(self, inner: Transport, node: int, recorder: LatencyRecorder) -> None:
        self._inner, self._node, self._rec = inner, node, recorder

    def send(self, frame, dst: Destination) -> None:
        rec = self._rec
        if rec._pending and dst == self._node and frame[0] & 0x7F == _PREQ:
            t = rec.clock()  # handed to the socket now
            self._inner.send(frame, dst)
            rec.sent(t)
        else:
            self._inner.send(frame, dst)

    def __getattr__(self, name: str) -> Any:  # recv, fileno, counters, close ...
        return getattr(self._inner, name)
