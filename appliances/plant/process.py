"""The plant process: the offline Plant paced to the wall clock and wired to zenoh.

Inputs: `cell/io/outputs` (valves, light), `cell/drive/angles` (robot) and `cell/user/buttons`
(a user pressing E-stops / reset), polled once per tick from zenoh channels (inputs.py), so no
Python runs on zenoh's threads and the simulation stays single-threaded and repeatable.
Outputs: every tick's events and labels, each finished frame, the ground truth (10 records per
message, i.e. 100 messages/s), the button states (on change and at 10 Hz) and, at 10 Hz, the
sensors' output so far (`cell/plant/sensor_output`: messages, events and bytes, for data rates).

Lean by construction (the plant is the world, not a device: it must not eat the cell's CPU):
- the tick writes events, labels and truth straight into the payloads that are published
  (bus.PayloadBuffer), and the frame camera renders into its payload; zenoh copies each payload
  once, nothing else does;
- a stream nobody subscribes to (labels in a running cell: only recorders read them) is neither
  assembled into a payload nor put (BusPublisher.matching);
- no per-tick allocation on the path: the objects the loop made at start-up are frozen out of
  the garbage collector's view (gc.freeze), so its young-generation passes stay short.

Pacing: tick k ends at plant time (k+1)·tick; the loop sleeps until start + that / speed_factor on
CLOCK_MONOTONIC. A tick that ends late is counted (late_ticks, max_lag_ms) and the loop catches
up without sleeping: the plant keeps its own time grid (timestamps t0 + plant time), it never
skips physics.
"""
from __future__ import annotations

import gc
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from appliances.common import bus
from appliances.common.bus import BUTTONS_DTYPE, Button, Key
from appliances.common.events import EVENT_DTYPE
from appliances.plant.core import Plant
from appliances.plant.inputs import PolledInputs
from epl.clock import mono_ns, now_ns

TRUTH_PER_MESSAGE = 10
BUTTONS_PERIOD_S = 0.1
#: event payload room at start (records); it grows to the largest tick seen (a light switch)
EVENT_ROOM = 4096
#: frame payloads kept for reuse: one is in flight per tick at 64 fps and 1 ms ticks
FRAME_POOL = 2


@dataclass
class ProcessStats:
    ticks: int = 0
    late_ticks: int = 0  # ticks finished after their deadline (+1 ms slack)
    max_lag_ms: float = 0.0
    max_lag_at_s: float = 0.0  # plant time of that tick (a stall at start-up or mid-run?)
    events: int = 0
    frames: int = 0
    outputs_received: int = 0
    angles_received: int = 0
    button_cmds: int = 0
    bad_button_cmds: int = 0
    bad_inputs: int = 0  # input payloads that did not decode (dropped)
    events_unread: int = 0  # ticks whose events nobody subscribed to (not sent)
    frames_unread: int = 0  # frames nobody subscribed to (not rendered, not sent)


class _Payloads:
    """The TickSink of the real-time loop: the plant writes its tick into the payloads the
    publishers send (see core.TickSink)."""

    def __init__(self, proc: PlantProcess) -> None:
        self.proc = proc
        self.events = proc.pub_events.buffer((EVENT_ROOM,))
        self.labels = proc.pub_labels.buffer((EVENT_ROOM,))
        self.truth = proc.pub_truth.buffer((TRUTH_PER_MESSAGE,))
        self._truth_slots = [self.truth.arrays[0][k:k + 1] for k in range(TRUTH_PER_MESSAGE)]
        self.slot = 0
        self._frame_shape = proc.plant.config.frame_shape
        self.frames_free: list[bus.PayloadBuffer] = []
        self.frames_out: list[bus.PayloadBuffer] = []

    def truth_record(self) -> np.ndarray:
        return self._truth_slots[self.slot]

    def event_room(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        if n > len(self.events.arrays[0]):  # a burst (light switch): room for it from now on
            room = max(n, 2 * len(self.events.arrays[0]))
            self.events = self.proc.pub_events.buffer((room,))
            self.labels = self.proc.pub_labels.buffer((room,))
        return self.events.arrays[0], self.labels.arrays[0]

    def frame_buffers(self) -> tuple[np.ndarray, np.ndarray] | None:
        proc = self.proc
        if not (proc.publish_frames and proc.pub_frames.matching):
            proc.stats.frames_unread += 1  # nobody would see it: not rendered
            return None
        buf = (self.frames_free.pop() if self.frames_free
               else self.proc.pub_frames.buffer((1,), self._frame_shape))
        self.frames_out.append(buf)
        return buf.arrays[0], buf.arrays[1]


class PlantProcess:
    def __init__(self, plant: Plant, session: object, *, publish_frames: bool = True,
                 replay: object | None = None) -> None:
        """replay: publishes a recording's events instead of the simulated event camera's
        (``eplcell up --events-from``): anything with ``between(t0_us, t1_us, base_us)`` (the
        events of plant time [t0_us, t1_us), stamped base_us + plant time) and ``labels(n)``."""
        self.plant = plant
        self.replay = replay
        self.session = session
        self.stats = ProcessStats()
        self.publish_frames = publish_frames and plant.frame_cam is not None
        self.stop = threading.Event()
        self.pub_events = bus.BusPublisher(session, Key.EVENTS)
        self.pub_labels = bus.BusPublisher(session, Key.LABELS)
        self.pub_frames = bus.BusPublisher(session, Key.FRAMES)
        self.pub_truth = bus.BusPublisher(session, Key.TRUTH)
        self.pub_buttons = bus.BusPublisher(session, Key.BUTTONS)
        self.pub_output = bus.BusPublisher(session, Key.SENSOR_OUTPUT)
        self._output = np.zeros(1, bus.SENSOR_OUTPUT_DTYPE)
        self.inputs = PolledInputs(session)
        self._payloads = _Payloads(self)

    def _apply_inputs(self) -> bool:
        """Hand the newest inputs to the plant; True if a button command came."""
        return self.inputs.apply(self.plant)

    def _publish_buttons(self, t_ns: int) -> None:
        b = self.plant.buttons
        rec = np.zeros(1, BUTTONS_DTYPE)
        rec["t_ns"] = t_ns
        rec["estop_cabinet"] = (b >> Button.ESTOP_CABINET) & 1
        rec["estop_robot"] = (b >> Button.ESTOP_ROBOT) & 1
        rec["reset"] = (b >> Button.RESET) & 1
        self.pub_buttons.put([rec], t_data_ns=t_ns)

    def _publish_replay(self, t0_ns: int, t1_ns: int) -> int:
        """The recording's events of this tick in place of the simulated ones."""
        base = self.plant.t0_ns
        ev = self.replay.between((t0_ns - base) // 1000, (t1_ns - base) // 1000, base // 1000)
        self.pub_events.put([ev], t_data_ns=t1_ns)
        if self.pub_labels.matching:
            self.pub_labels.put([self.replay.labels(len(ev))], t_data_ns=t1_ns)
        return len(ev)

    def _publish_output(self, t_ns: int) -> None:
        """The sensors' output so far (cumulative), for whoever reports data rates: counted
        here, where it is produced, so no reader has to take every frame just to count it."""
        o, ev, fr = self._output, self.pub_events, self.pub_frames
        o["t_ns"], o["event_messages"], o["events"] = t_ns, ev.seq, self.stats.events
        o["event_bytes"], o["frame_messages"], o["frame_bytes"] = ev.sent_bytes, fr.seq, fr.sent_bytes
        self.pub_output.put([o], t_data_ns=t_ns)

    def _sync_stats(self) -> None:
        s, i = self.stats, self.inputs.stats
        s.outputs_received, s.angles_received = i.outputs_received, i.angles_received
        s.button_cmds, s.bad_button_cmds, s.bad_inputs = i.button_cmds, i.bad_button_cmds, i.malformed

    def run(self, duration_s: float | None = None, speed_factor: float = 1.0,
            valves: Callable[[float], int] | None = None) -> ProcessStats:
        """Tick until stopped (or duration_s plant seconds). `valves(t)` stands in for the I/O
        node (benchmarks); normally the outputs come from cell/io/outputs."""
        plant, st, pay = self.plant, self.stats, self._payloads
        pub_events, pub_labels, pub_frames, pub_truth = (self.pub_events, self.pub_labels,
                                                         self.pub_frames, self.pub_truth)
        tick_ns = plant.config.tick_s * 1e9 / speed_factor
        n_ticks = None if duration_s is None else int(round(duration_s / plant.config.tick_s))
        buttons_every = max(1, int(round(BUTTONS_PERIOD_S / plant.config.tick_s)))
        gc.collect()
        gc.freeze()  # start-up objects (numba, zenoh, numpy) leave the collector's generations
        # plant time 0 = the pacing clock's start, taken after the collection above: rebasing
        # before it aged every timestamp by the collection's 50-90 ms, and the camera's tracker
        # then dropped its positions as older than max_age (the cell stopped following the ball)
        if plant.tick_index == 0:
            plant.rebase(now_ns())
        start = mono_ns()
        try:
            while not self.stop.is_set() and (n_ticks is None or st.ticks < n_ticks):
                changed = self._apply_inputs()
                if valves is not None:
                    plant.set_outputs(valves(plant.t_us * 1e-6), plant.light.output)
                tick = plant.advance(pay)
                # a sensor reports what happened only after it happened: the tick is computed
                # ahead and published when its end is reached (publishing at once sent events up
                # to a tick before their own time stamps, which shortened every latency measured)
                st.ticks += 1
                deadline = start + st.ticks * tick_ns
                lag = mono_ns() - deadline
                if lag > 0:
                    if lag > 1e6:
                        st.late_ticks += 1
                    if lag > st.max_lag_ms * 1e6:
                        st.max_lag_ms = lag / 1e6
                        st.max_lag_at_s = st.ticks * plant.config.tick_s
                else:
                    time.sleep(-lag / 1e9)
                n, t1 = tick.n_events, tick.t1_ns
                if self.replay is not None:
                    n = self._publish_replay(tick.t0_ns, t1)
                else:
                    if pub_events.matching:
                        pub_events.put_buffer(pay.events, n, t_data_ns=t1)
                    else:
                        st.events_unread += 1
                    if pub_labels.matching:
                        pub_labels.put_buffer(pay.labels, n, t_data_ns=t1)
                st.events += n
                for buf in pay.frames_out:
                    pub_frames.put_buffer(buf, t_data_ns=int(buf.arrays[0]["t_start_ns"][0]))
                    st.frames += 1
                    if len(pay.frames_free) < FRAME_POOL:
                        pay.frames_free.append(buf)
                pay.frames_out.clear()
                pay.slot += 1
                if pay.slot == TRUTH_PER_MESSAGE:
                    pub_truth.put_buffer(pay.truth, t_data_ns=t1)
                    pay.slot = 0
                periodic = st.ticks % buttons_every == 0
                if changed or periodic:  # a button command shows at once, else periodically
                    self._publish_buttons(t1)
                    self._sync_stats()
                if periodic:
                    self._publish_output(t1)
        finally:
            gc.unfreeze()
            self._sync_stats()
        return st

    def close(self) -> None:
        self.inputs.close()
        for p in (self.pub_events, self.pub_labels, self.pub_frames, self.pub_truth, self.pub_buttons,
                  self.pub_output):
            p.close()


#: the published event layout (a test checks the payload against bus.encode)
assert EVENT_DTYPE.itemsize == 13
