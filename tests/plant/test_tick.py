"""One tick as one compiled call (tick.py via Plant.advance): the same outputs as Plant.step,
written into a sink's arrays, and frames nobody reads leave the camera's stream unchanged."""
from __future__ import annotations

import numpy as np

from appliances.cn_io.paths import ValveSequencer
from appliances.common import bus
from appliances.common.bus import FRAME_META_DTYPE, TRUTH_DTYPE
from appliances.common.events import EVENT_DTYPE, LABEL_DTYPE
from appliances.plant.core import Plant, PlantConfig


class Sink:
    """Reused buffers, as the real-time loop's payloads (bus.PayloadBuffer views with
    ``payloads``); frames only every other one with ``frames_every=2``."""

    def __init__(self, frames_every: int = 1, payloads: bool = False) -> None:
        self.payloads = payloads
        if payloads:
            self.truth = bus.PayloadBuffer(bus.SCHEMAS[bus.Key.TRUTH], [(3,)]).arrays[0]
        else:
            self.truth = np.zeros(3, TRUTH_DTYPE)
        self._room(8)
        self.frames_every = frames_every
        self.asked = 0

    def _room(self, n: int) -> None:
        if self.payloads:
            self.ev = bus.PayloadBuffer(bus.SCHEMAS[bus.Key.EVENTS], [(n,)]).arrays[0]
            self.lab = bus.PayloadBuffer(bus.SCHEMAS[bus.Key.LABELS], [(n,)]).arrays[0]
        else:
            self.ev, self.lab = np.zeros(n, EVENT_DTYPE), np.zeros(n, LABEL_DTYPE)

    def truth_record(self) -> np.ndarray:
        return self.truth[1:2]

    def event_room(self, n: int):
        if n > len(self.ev):
            self._room(2 * n)
        return self.ev, self.lab

    def frame_buffers(self):
        self.asked += 1
        if (self.asked - 1) % self.frames_every:
            return None
        if self.payloads:
            return tuple(bus.PayloadBuffer(bus.SCHEMAS[bus.Key.FRAMES], [(1,), (480, 640)]).arrays)
        return np.zeros(1, FRAME_META_DTYPE), np.zeros((480, 640), np.uint8)


def _drive(plant: Plant, seq: ValveSequencer, k: int) -> None:
    t = plant.t_us * 1e-6
    plant.set_outputs(seq.step(t), not (0.2 < t < 0.3))
    if k % 4 == 0:
        plant.set_angles(2.0 + 0.2 * np.sin(k / 100), 1.0 + 0.1 * np.cos(k / 80))


def test_advance_into_a_sink_gives_what_step_gives() -> None:
    a, b = Plant(seed=5, t0_ns=10**18), Plant(seed=5, t0_ns=10**18)
    sa, sb = ValveSequencer("loop", "high"), ValveSequencer("loop", "high")
    sink = Sink(payloads=True)  # views into payloads, as the real-time loop's
    n_frames = 0
    for k in range(600):  # 0.6 s: the ball moving, the light off and on again, the robot
        _drive(a, sa, k)
        _drive(b, sb, k)
        tick = a.step()
        r = b.advance(sink)
        assert (r.t0_ns, r.t1_ns) == (tick.t0_ns, tick.t1_ns)
        assert r.events[:r.n_events].tobytes() == tick.events.tobytes()
        assert r.labels[:r.n_events].tobytes() == tick.labels.tobytes()
        assert sink.truth[1].tobytes() == tick.truth[0].tobytes()
        assert len(r.frames) == len(tick.frames)
        for (m1, i1), (m2, i2) in zip(r.frames, tick.frames):
            assert m1.tobytes() == m2.tobytes() and np.array_equal(i1, i2)
            n_frames += 1
    assert n_frames == 39 and a.dvs.lost == b.dvs.lost == 0
    assert np.isfinite(sink.truth[1]["tcp_x_mm"])


def test_skipped_frames_leave_the_others_unchanged() -> None:
    """A frame nobody reads is not rendered, but the camera's noise stream still advances."""
    a, b = Plant(seed=2), Plant(seed=2)
    every, half = Sink(), Sink(frames_every=2)
    got_a, got_b = [], []
    for _ in range(200):
        got_a += a.advance(every).frames
        got_b += b.advance(half).frames
    assert len(got_a) == 13 and len(got_b) == 7
    for (ma, ia), (mb, ib) in zip(got_a[::2], got_b):
        assert ma["index"][0] == mb["index"][0] and np.array_equal(ia, ib)
    assert a.frame_cam.index == b.frame_cam.index == 13


def test_event_burst_of_a_light_switch_fits_and_is_time_ordered() -> None:
    plant = Plant(seed=1, config=PlantConfig(frames=False))
    sink = Sink()
    total = 0
    for k in range(30):
        plant.set_outputs(0, k < 5)
        r = plant.advance(sink)
        ev = r.events[:r.n_events]
        assert np.all(np.diff(ev["t"]) >= 0)
        total += r.n_events
    assert total > 128 * 128 and plant.dvs.lost == 0


class _Replay:
    """The replay interface PlantProcess takes (eplcell up --events-from): one event per tick."""

    def __init__(self) -> None:
        self.calls: list[tuple[int, int, int]] = []

    def between(self, t0_us: int, t1_us: int, base_us: int) -> np.ndarray:
        self.calls.append((t0_us, t1_us, base_us))
        ev = np.zeros(1, EVENT_DTYPE)
        ev["t"], ev["x"], ev["y"], ev["p"] = base_us + t0_us, 7, 9, 1
        return ev

    @staticmethod
    def labels(n: int) -> np.ndarray:
        return np.full(n, 255, LABEL_DTYPE)


def test_process_publishes_a_replay_instead_of_the_simulated_events(endpoint: str) -> None:
    import time

    from appliances.plant.process import PlantProcess

    a = bus.open_session(listen=[endpoint])
    b = bus.open_session(listen=[], connect=[endpoint])
    try:
        sub = bus.BusSubscriber(b, bus.Key.EVENTS)
        replay = _Replay()
        proc = PlantProcess(Plant(seed=1, config=PlantConfig(frames=False)), a, replay=replay)
        deadline = time.monotonic() + 20
        while not proc.pub_events.matching and time.monotonic() < deadline:
            time.sleep(0.05)
        st = proc.run(0.3)
        proc.close()
        time.sleep(0.3)
        got = sub.drain()
        assert st.events == 300 and len(replay.calls) == 300
        assert [c[:2] for c in replay.calls[:2]] == [(0, 1000), (1000, 2000)]
        assert len(got) >= 250 and all(len(m["events"]) == 1 for m in got)
        assert got[-1]["events"]["x"][0] == 7
    finally:
        b.close()
        a.close()


def test_plant_time_starts_when_the_ticks_do_not_before_the_start_up_collection(
        monkeypatch, endpoint: str) -> None:
    """A slow start (gc.collect of numba's and zenoh's objects took 50-90 ms) must not age the
    timestamps: plant time 0 is taken after it, as the first tick starts."""
    import gc
    import time

    from appliances.plant import process as plant_process
    from appliances.plant.process import PlantProcess
    from epl.clock import now_ns

    slow_collect = gc.collect

    def collect(*a):
        time.sleep(0.2)
        return slow_collect(*a)

    monkeypatch.setattr(plant_process.gc, "collect", collect)
    a = bus.open_session(listen=[endpoint])
    try:
        plant = Plant(seed=1, config=PlantConfig(frames=False))
        proc = PlantProcess(plant, a)
        before = now_ns()
        proc.run(0.01)
        proc.close()
        assert plant.t0_ns - before >= 200e6  # after the (slow) collection, not before it
    finally:
        a.close()
