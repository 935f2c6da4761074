"""Sensor-to-actuator latency as the panel sees it: sensor stamp -> the PReq carrying it leaves.

The control loop runs in the MN's process-data step; the drive's PReq built from it leaves
after it (later in the same cycle, or in the next). So the loop only marks the sample pending,
and at its next step settles it with the time the MN took, CLOCK_REALTIME, when it handed the
drive's next PReq to the socket (CnView.preq_t_ns): that is the latency's end, exact, not an
estimate from the cycle grid. Two figures per used sample:

* ``sensor_to_preq``: the sensor stamp (event time / exposure start) -> PReq sent;
* ``arrival_to_preq``: when the sample reached the panel (the camera's PRes received, or the
  Modbus write accepted) -> PReq sent: the panel's own share.

Values go into preallocated rings (epl.dll.ring.SampleRing: no allocation in the cycle), each
with the time its PReq left; statistics are computed by the side thread that writes the app
status, and a run's samples are saved at its end (:meth:`LatencyRecorder.save`), so that the
self-score covers the window it scores the tracking error in (eplcell.report).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from appliances.common.npzfile import save_npz
from epl.clock import now_ns
from epl.dll.ring import SampleRing, order_stats

RING = 1 << 15
#: the samples a live summary covers (the newest): sorting them holds the GIL ~0.1 ms; the
#: last status of a run (final=True) covers the whole ring
LIVE_WINDOW = 4096
#: edges of the latency histogram in the app status, µs: 20 per decade from 10 µs to 10 s
#: (the self-score's picture draws it when there is no capture)
HIST_EDGES_US = tuple(round(10 * 10 ** (k / 20), 3) for k in range(121))
_HIST_EDGES_NS = np.array([e * 1000 for e in HIST_EDGES_US])


class LatencyRecorder:
    __slots__ = ("sensor", "arrival", "at", "_pending", "_stamp", "_arrival", "_marked",
                 "clock")

    def __init__(self, clock=now_ns) -> None:
        self.sensor = SampleRing(RING)  # sensor stamp -> PReq, ns
        self.arrival = SampleRing(RING)  # arrival -> PReq, ns (-1: the sample had none)
        self.at = SampleRing(RING)  # when the PReq left, CLOCK_REALTIME ns
        self._pending = False
        self._stamp = 0
        self._arrival = 0
        self._marked = 0
        self.clock = clock

    @property
    def n(self) -> int:
        """Samples recorded so far."""
        return self.sensor.count

    def pending(self, stamp_ns: int, arrival_ns: int) -> None:
        """A new sample went into the drive's next PReq (called by the control loop)."""
        self._pending = True
        self._stamp = stamp_ns
        self._arrival = arrival_ns
        self._marked = self.clock()

    def settle(self, preq_t_ns: int) -> None:
        """The drive's last PReq left at `preq_t_ns`: if that was after the sample was marked,
        the sample is complete (called at the start of the next step)."""
        if self._pending and preq_t_ns >= self._marked:
            self.sent(preq_t_ns)

    def sent(self, t_ns: int | None = None) -> None:
        """The PReq to the drive left at `t_ns` (now, if None)."""
        if not self._pending:
            return
        t = self.clock() if t_ns is None else t_ns
        self._pending = False
        self.sensor.append(t - self._stamp)
        self.arrival.append(t - self._arrival if self._arrival else -1)
        self.at.append(t)

    def arrays(self) -> tuple[int, np.ndarray, np.ndarray]:
        """(samples so far, sensor_to_preq, arrival_to_preq) ns of the retained samples, oldest
        first (copies; an arrival of -1: the sample had none)."""
        return self.n, self.sensor.newest(), self.arrival.newest()

    def save(self, path: str) -> None:
        """The retained samples, oldest first, as ``t_ns`` (PReq left, CLOCK_REALTIME),
        ``sensor_ns`` and ``arrival_ns`` in an .npz (side thread, at the end of a run)."""
        save_npz(path, t_ns=self.at.newest(), sensor_ns=self.sensor.newest(),
                 arrival_ns=self.arrival.newest())

    def stats(self, final: bool = False) -> dict[str, Any]:
        """Summaries for the app status (side thread): the newest LIVE_WINDOW samples, or the
        whole ring for a run's last status (``final``). The cycle thread needs the GIL every
        few hundred µs and a sort holds it: sorting Python lists of a full ring held it ~10 ms,
        four times a second, and the MN skipped cycles each time (docs/BENCHMARKS.md, "The
        panel's status snapshot")."""
        window = RING if final else LIVE_WINDOW
        s = np.sort(self.sensor.newest(window))
        a = self.arrival.newest(window)
        a = a[a >= 0]
        return {"samples": self.n, "sensor_to_preq_us": order_stats(s, is_sorted=True),
                "arrival_to_preq_us": order_stats(a),
                "sensor_to_preq_hist": _sorted_histogram_us(s)}


def _sorted_histogram_us(v: np.ndarray) -> dict[str, list]:
    """Counts of sorted ns values in the bins of :data:`HIST_EDGES_US` (values outside go to
    the end bins), from 121 binary searches instead of a pass over every value."""
    below = np.searchsorted(v, _HIST_EDGES_NS, side="left")
    counts = np.diff(below)
    counts[0] += below[0]  # under the first edge: clipped into the first bin
    counts[-1] += len(v) - below[-1]  # at or over the last edge: the last bin
    return {"edges_us": list(HIST_EDGES_US), "counts": counts.tolist()}
