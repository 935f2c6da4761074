"""The vision PC process: frames from zenoh -> pipeline -> Modbus/TCP to the panel.

Frames arrive on zenoh's thread, which only keeps the newest one (a frame that arrives while the
previous one is still being processed replaces the waiting one and is counted as overwritten:
the robot wants the latest ball, not a backlog). The main loop processes it, writes the result
with the frame's capture time (exposure start, t_data_ns of the bus message) and applies the
parameters read back for the next frame.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from appliances.common import bus
from appliances.common.bus import Key, Message
from appliances.common.modbus_map import BlobStatus
from appliances.vision_pc.modbus_client import PanelLink
from appliances.vision_pc.pipeline import BlobPipeline
from epl.dll.ring import SampleRing


@dataclass
class VisionStats:
    frames: int = 0
    overwritten: int = 0  # frames replaced before the loop got to them
    bad_frames: int = 0  # wrong shape / dtype: counted and dropped
    status: dict[str, int] = field(default_factory=lambda: {s.name: 0 for s in BlobStatus if s})
    param_updates: int = 0
    #: the pipeline's time of the newest frames: a ring, so the process's memory stays flat (a
    #: list of the first 100,000 grew 9 MiB/h for 26 min, then stood still; docs/bench_faults.md)
    proc_ns: SampleRing = field(default_factory=lambda: SampleRing(2048), repr=False)
    #: the algorithm's own cost (the OpenCV pipeline), apart from zenoh and Modbus: thread CPU
    #: time, and the positions it delivered (frames with a blob)
    algo_cpu_ns: int = 0
    delivered: int = 0
    started: float = field(default_factory=time.monotonic)

    def algorithm(self) -> dict:
        return {"cpu_ns": self.algo_cpu_ns, "positions_delivered": self.delivered,
                "uptime_s": time.monotonic() - self.started,
                "cpu_us_per_position": (self.algo_cpu_ns / 1000 / self.delivered)
                if self.delivered else None}


class VisionProcess:
    def __init__(self, session: object, link: PanelLink,
                 pipeline: BlobPipeline | None = None) -> None:
        self.link = link
        self.pipeline = pipeline or BlobPipeline()
        self.stats = VisionStats()
        self.stop = threading.Event()
        self._pending: Message | None = None
        self._cv = threading.Condition()
        self.sub = bus.BusSubscriber(session, Key.FRAMES, self._on_frame)

    def _on_frame(self, msg: Message) -> None:
        with self._cv:
            if self._pending is not None:
                self.stats.overwritten += 1
            self._pending = msg
            self._cv.notify()

    def step(self, msg: Message) -> None:
        """One frame through the pipeline and the link."""
        st = self.stats
        img = msg["image"]
        meta = msg["meta"]
        cpu0 = time.thread_time_ns()
        try:
            res = self.pipeline.process(np.asarray(img))
        except ValueError:
            st.bad_frames += 1
            return
        finally:
            st.algo_cpu_ns += time.thread_time_ns() - cpu0
        st.frames += 1
        if res.status == BlobStatus.OK:
            st.delivered += 1
        st.status[res.status.name] += 1
        st.proc_ns.append(res.proc_ns)
        index = int(meta["index"][0]) if len(meta) else st.frames
        params = self.link.exchange(res, index, msg.t_data_ns)
        if params is not None and params != self.pipeline.params:
            self.pipeline.set_params(params)
            st.param_updates += 1

    def run(self, duration_s: float | None = None) -> VisionStats:
        end = None if duration_s is None else time.monotonic() + duration_s
        while not self.stop.is_set() and (end is None or time.monotonic() < end):
            with self._cv:
                if self._pending is None:
                    self._cv.wait(0.1)
                msg, self._pending = self._pending, None
            if msg is not None:
                self.step(msg)
        return self.stats

    def close(self) -> None:
        self.sub.close()
        self.link.close()
