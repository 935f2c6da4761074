"""The plant process: the offline Plant paced to the wall clock and wired to zenoh.

Subscribes `cell/io/outputs` (valves, light), `cell/drive/angles` (robot) and `cell/user/buttons`
(a user pressing E-stops / reset); publishes every tick's events and labels, each finished frame,
the ground truth (10 records per message, i.e. 100 messages/s) and the button states (on change
and at 10 Hz). Inputs arriving on zenoh's threads are only stored; the loop applies them at the
start of the next tick, so the simulation itself is single-threaded and stays repeatable.

Pacing: tick k ends at plant time (k+1)·tick; the loop sleeps until start + that / speed_factor on
CLOCK_MONOTONIC. A tick that ends late is counted (late_ticks, max_lag_ms) and the loop catches
up without sleeping: the plant keeps its own time grid (timestamps t0 + plant time), it never
skips physics.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from appliances.common import bus
from appliances.common.bus import BUTTONS_DTYPE, Button, Key, Message
from appliances.plant.core import Plant
from epl.clock import mono_ns, now_ns

TRUTH_PER_MESSAGE = 10
BUTTONS_PERIOD_S = 0.1


@dataclass
class ProcessStats:
    ticks: int = 0
    late_ticks: int = 0  # ticks finished after their deadline (+1 ms slack)
    max_lag_ms: float = 0.0
    events: int = 0
    frames: int = 0
    outputs_received: int = 0
    angles_received: int = 0
    button_cmds: int = 0
    bad_button_cmds: int = 0


class PlantProcess:
    def __init__(self, plant: Plant, session: object, *, publish_frames: bool = True,
                 replay=None) -> None:
        """replay: an appliances.plant.replay.EventReplay whose events are published instead
        of the simulated event camera's (eplcell up --events-from)."""
        self.plant = plant
        self.replay = replay
        self.session = session
        self.stats = ProcessStats()
        self.publish_frames = publish_frames and plant.frame_cam is not None
        self._pending_outputs: tuple[int, bool] | None = None
        self._pending_angles: tuple[float, float] | None = None
        self._pending_buttons: list[tuple[int, bool]] = []
        self._lock = threading.Lock()
        self.stop = threading.Event()
        self.pub_events = bus.BusPublisher(session, Key.EVENTS)
        self.pub_labels = bus.BusPublisher(session, Key.LABELS)
        self.pub_frames = bus.BusPublisher(session, Key.FRAMES) if self.publish_frames else None
        self.pub_truth = bus.BusPublisher(session, Key.TRUTH)
        self.pub_buttons = bus.BusPublisher(session, Key.BUTTONS)
        self.subs = [
            bus.BusSubscriber(session, Key.OUTPUTS, self._on_outputs),
            bus.BusSubscriber(session, Key.ANGLES, self._on_angles),
            bus.BusSubscriber(session, Key.BUTTON_CMD, self._on_button),
        ]

    # zenoh threads: store only
    def _on_outputs(self, msg: Message) -> None:
        rec = msg["outputs"]
        if len(rec):
            self._pending_outputs = (int(rec["valves"][-1]), bool(rec["light"][-1]))
            self.stats.outputs_received += 1

    def _on_angles(self, msg: Message) -> None:
        rec = msg["angles"]
        if len(rec) and np.isfinite(rec["motor1_rad"][-1]) and np.isfinite(rec["motor2_rad"][-1]):
            self._pending_angles = (float(rec["motor1_rad"][-1]), float(rec["motor2_rad"][-1]))
            self.stats.angles_received += 1

    def _on_button(self, msg: Message) -> None:
        with self._lock:
            for rec in msg["cmd"]:
                if int(rec["button"]) in Button._value2member_map_ and int(rec["pressed"]) in (0, 1):
                    self._pending_buttons.append((int(rec["button"]), bool(rec["pressed"])))
                    self.stats.button_cmds += 1
                else:
                    self.stats.bad_button_cmds += 1

    def _apply_inputs(self) -> bool:
        """Hand the stored inputs to the plant; True if a button changed."""
        out, self._pending_outputs = self._pending_outputs, None
        if out is not None:
            self.plant.set_outputs(*out)
        ang, self._pending_angles = self._pending_angles, None
        if ang is not None:
            self.plant.set_angles(*ang)
        with self._lock:
            cmds, self._pending_buttons = self._pending_buttons, []
        before = self.plant.buttons
        for b, pressed in cmds:
            self.plant.set_button(Button(b), pressed)
        return self.plant.buttons != before or bool(cmds)

    def _publish_buttons(self, t_ns: int) -> None:
        b = self.plant.buttons
        rec = np.zeros(1, BUTTONS_DTYPE)
        rec["t_ns"] = t_ns
        rec["estop_cabinet"] = (b >> Button.ESTOP_CABINET) & 1
        rec["estop_robot"] = (b >> Button.ESTOP_ROBOT) & 1
        rec["reset"] = (b >> Button.RESET) & 1
        self.pub_buttons.put([rec], t_data_ns=t_ns)

    def run(self, duration_s: float | None = None, speed_factor: float = 1.0,
            valves: Callable[[float], int] | None = None) -> ProcessStats:
        """Tick until stopped (or duration_s plant seconds). `valves(t)` stands in for the I/O
        node (benchmarks); normally the outputs come from cell/io/outputs."""
        plant, st = self.plant, self.stats
        tick_ns = plant.config.tick_s * 1e9 / speed_factor
        if plant.tick_index == 0:
            plant.rebase(now_ns())  # plant time 0 = now, not when the process began
        start = mono_ns()
        truth: list[np.ndarray] = []
        n_ticks = None if duration_s is None else int(round(duration_s / plant.config.tick_s))
        buttons_every = max(1, int(round(BUTTONS_PERIOD_S / plant.config.tick_s)))
        while not self.stop.is_set() and (n_ticks is None or st.ticks < n_ticks):
            changed = self._apply_inputs()
            if valves is not None:
                plant.set_outputs(valves(plant.t_us * 1e-6), plant.light.output)
            tick = plant.step()
            if self.replay is not None:
                t0 = plant.t0_ns
                tick.events = self.replay.between((tick.t0_ns - t0) // 1000,
                                                  (tick.t1_ns - t0) // 1000, t0 // 1000)
                tick.labels = self.replay.labels(len(tick.events))
            # a sensor reports what happened only after it happened: the tick is computed
            # ahead and published when its end is reached (publishing at once sent events up
            # to a tick before their own time stamps, which shortened every latency measured)
            st.ticks += 1
            deadline = start + st.ticks * tick_ns
            lag = mono_ns() - deadline
            if lag > 0:
                if lag > 1e6:
                    st.late_ticks += 1
                st.max_lag_ms = max(st.max_lag_ms, lag / 1e6)
            else:
                time.sleep(-lag / 1e9)
            self.pub_events.put([tick.events], t_data_ns=tick.t1_ns)
            self.pub_labels.put([tick.labels], t_data_ns=tick.t1_ns)
            st.events += len(tick.events)
            if self.pub_frames is not None:
                for meta, img in tick.frames:
                    self.pub_frames.put([meta, img], t_data_ns=int(meta["t_start_ns"][0]))
                    st.frames += 1
            truth.append(tick.truth)
            if len(truth) >= TRUTH_PER_MESSAGE:
                self.pub_truth.put([np.concatenate(truth)], t_data_ns=tick.t1_ns)
                truth.clear()
            if changed or st.ticks % buttons_every == 0:
                self._publish_buttons(tick.t1_ns)
        return st

    def close(self) -> None:
        for s in self.subs:
            s.close()
        for p in (self.pub_events, self.pub_labels, self.pub_frames, self.pub_truth, self.pub_buttons):
            if p is not None:
                p.close()
