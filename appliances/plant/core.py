"""The plant as a pure, seeded simulation: `Plant(seed=...).run(duration_s)` yields one Tick per
physics tick (1 ms) with the events, labels, finished frames and ground truth of that tick.

No zenoh here: the real-time process (process.py) and the offline users (tests, LDSI datasets,
benchmarks) drive the same object. Time: plant time 0 is `t0_ns` (CLOCK_REALTIME ns; the process
passes now_ns() at start, offline it defaults to 0); every timestamp the plant makes is t0 + plant
time, so at speed factor 1 they are wall-clock time.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from appliances.common.bus import FRAME_META_DTYPE, TRUTH_DTYPE, Button
from appliances.common.events import EVENT_DTYPE, LABEL_DTYPE
from appliances.common.geometry import (BALL_RADIUS_MM, EVENT_CAMERA, FRAME_CAMERA, TABLE_X_MM,
                                        TABLE_Y_MM)
from appliances.plant import tick as T
from appliances.plant.dvs import DVSParams, EventCamera
from appliances.plant.framecam import FrameCamera, FrameCamParams
from appliances.plant.mechanics import Mechanics, MechanicsParams
from appliances.plant.robot import Robot
from appliances.plant.scene import Light, SceneParams

_HISTORY = 512  # physics samples kept for the frame camera's exposure (128 ms at 0.25 ms)


@dataclass(frozen=True, slots=True)
class PlantConfig:
    mechanics: MechanicsParams = MechanicsParams()
    scene: SceneParams = SceneParams()
    dvs: DVSParams = DVSParams()
    frame: FrameCamParams = FrameCamParams()
    tick_s: float = 1e-3
    ball_start_mm: tuple[float, float] = (TABLE_X_MM / 2, TABLE_Y_MM / 2)
    ball_start_v_mm_s: tuple[float, float] = (0.0, 0.0)
    light_on: bool = True
    frames: bool = True  # render the frame camera (off: events only, for event datasets)

    @property
    def frame_shape(self) -> tuple[int, int]:
        return FRAME_CAMERA.height, FRAME_CAMERA.width

    def __post_init__(self) -> None:
        n = self.tick_s / self.mechanics.dt_s
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise ValueError(f"tick {self.tick_s} s must be a whole number of physics steps "
                             f"({self.mechanics.dt_s} s)")


@dataclass(slots=True)
class Tick:
    """What happened in one tick [t0_ns, t1_ns)."""

    t0_ns: int
    t1_ns: int
    events: np.ndarray  # EVENT_DTYPE, time-ordered
    labels: np.ndarray  # LABEL_DTYPE, index-aligned with events
    truth: np.ndarray  # one TRUTH_DTYPE record at t1
    frames: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # (meta, image)


class TickSink(Protocol):
    """Where :meth:`Plant.advance` writes a tick: the real-time loop hands out views into the
    payloads it publishes, so nothing is copied between the kernels and zenoh."""

    def truth_record(self) -> np.ndarray:
        """A TRUTH_DTYPE array; the tick writes its record at index 0."""

    def event_room(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """EVENT_DTYPE and LABEL_DTYPE arrays with room for n events (written from index 0)."""

    def frame_buffers(self) -> tuple[np.ndarray, np.ndarray] | None:
        """One FRAME_META_DTYPE record and a (H, W) uint8 image to render a frame into, or None
        when nobody will see the frame (it is then not rendered)."""


class _FreshArrays:
    """The offline sink: new arrays of the exact size, owned by the Tick."""

    def __init__(self, height: int, width: int) -> None:
        self.shape = (height, width)

    def truth_record(self) -> np.ndarray:
        return np.zeros(1, TRUTH_DTYPE)

    def event_room(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        return np.empty(n, EVENT_DTYPE), np.empty(n, LABEL_DTYPE)

    def frame_buffers(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros(1, FRAME_META_DTYPE), np.empty(self.shape, np.uint8)


@dataclass(slots=True)
class TickResult:
    """What :meth:`Plant.advance` wrote: n events into the sink's arrays, the truth record, and
    the frames whose exposure ended in the tick."""

    t0_ns: int
    t1_ns: int
    n_events: int
    events: np.ndarray  # the sink's arrays; the tick's events are [:n_events]
    labels: np.ndarray
    truth: np.ndarray
    frames: list[tuple[np.ndarray, np.ndarray]]


class Plant:
    """Table, ball, light, valves, robot and both cameras, advanced tick by tick."""

    def __init__(self, seed: int = 0, config: PlantConfig = PlantConfig(), t0_ns: int = 0) -> None:
        self.config = config
        self.seed = seed
        self.t0_ns = t0_ns
        self.mech = Mechanics(config.mechanics, config.ball_start_mm, config.ball_start_v_mm_s)
        self.light = Light(config.scene, config.light_on)
        self.dvs = EventCamera(config.dvs, config.scene, seed=seed, t0_us=t0_ns // 1000)
        self.frame_cam = FrameCamera(config.frame, config.scene, seed=seed) if config.frames else None
        self.robot = Robot()
        self.valves = 0
        self.buttons = 0
        self.tick_index = 0
        self._n_sub = round(config.tick_s / config.mechanics.dt_s)
        self._dt_us = config.mechanics.dt_s * 1e6
        self.dvs.reset(config.ball_start_mm, float(self.light.illumination(self.light.level)))
        # ring of (t_us, x, y, light level) for the frame camera's exposures
        self._hist = np.zeros((_HISTORY, 4))
        self._hist[:, 1:3] = config.ball_start_mm
        self._hist[:, 3] = self.light.level
        self._hist[:, 0] = -np.arange(_HISTORY)[::-1] * self._dt_us
        self._next_frame = 0
        self._frame_due_us = self._frame_times(0)[1]
        self._offs_us = np.arange(0, self._n_sub + 1) * self._dt_us
        self._offs_s = self._offs_us[1:] * 1e-6
        self._traj = np.empty((self._n_sub, 4))
        self._samp = np.zeros((5, self._n_sub + 1))
        self._iv, self._fv = T.new_vectors()
        self._iv[T.IV_REFRACTORY] = int(config.dvs.refractory_us)
        self._iv[T.IV_WIDTH] = EVENT_CAMERA.width
        self._fp = np.zeros(T.FP_SIZE)
        sc = config.scene
        self._fp[[T.FP_R, T.FP_BALL_REFL, T.FP_EPS, T.FP_AMBIENT, T.FP_LIGHT_ON, T.FP_MARGIN]] = (
            BALL_RADIUS_MM, sc.ball_reflectance, config.dvs.log_eps, sc.ambient, sc.light_on,
            self.dvs.ball_px + 2.0)
        self._fp[T.FP_P:T.FP_P + 12] = self.dvs.P.ravel()
        self._fresh = _FreshArrays(*config.frame_shape) if config.frames else _FreshArrays(0, 0)
        self._set_robot_truth()

    # --- inputs (what the other appliances drive) --------------------------------------------
    def rebase(self, t0_ns: int) -> None:
        """Move plant time 0 to ``t0_ns`` (CLOCK_REALTIME) before the first tick: the real-time
        loop calls it as it starts, so the set-up time (sessions, JIT warm-up) does not age
        every timestamp the plant will ever publish."""
        if self.tick_index:
            raise RuntimeError("rebase() only before the first tick")
        self.t0_ns = t0_ns
        self.dvs.t0_us = t0_ns // 1000

    def set_outputs(self, valves: int, light: bool) -> None:
        """The I/O node's digital outputs: 8 valve bits and the table light."""
        self.valves = int(valves) & 0xFF
        self.light.output = bool(light)

    def set_angles(self, motor1_rad: float, motor2_rad: float) -> None:
        self.robot.set_angles(motor1_rad, motor2_rad)
        self._set_robot_truth()

    def _set_robot_truth(self) -> None:
        tcp = self.robot.tcp() or (math.nan, math.nan)
        ang = self.robot.angles or (math.nan, math.nan)
        fv = self._fv
        fv[T.FV_TCP_X], fv[T.FV_TCP_Y] = tcp
        fv[T.FV_ANG_1], fv[T.FV_ANG_2] = ang

    def set_button(self, button: Button, pressed: bool) -> None:
        bit = 1 << int(button)
        self.buttons = (self.buttons | bit) if pressed else (self.buttons & ~bit)

    # --- time --------------------------------------------------------------------------------
    @property
    def t_us(self) -> float:
        """Plant time of the end of the last tick, µs since t0."""
        return self.tick_index * self.config.tick_s * 1e6

    def step(self) -> Tick:
        """One tick with its outputs in new arrays (offline users keep them)."""
        r = self.advance(self._fresh)
        return Tick(r.t0_ns, r.t1_ns, r.events, r.labels, r.truth, r.frames)

    def advance(self, sink: TickSink) -> TickResult:
        """One tick written into ``sink``'s arrays (the real-time loop's payloads)."""
        n_sub = self._n_sub
        t_start = self.t_us
        light = self.light
        iv, fv, samp = self._iv, self._fv, self._samp
        level0 = light.level
        target = 1.0 if light.output else 0.0
        if level0 != target:  # ramping: the LED driver's exponential, as Light computes it
            samp[T.S_LEVEL, 0] = level0
            samp[T.S_LEVEL, 1:] = light.advance(self._offs_s)
            iv[T.IV_STEADY] = 0
            light_mean = float(samp[T.S_LEVEL, 0] + samp[T.S_LEVEL, -1]) / 2
        else:
            iv[T.IV_STEADY] = 1
            light_mean = float(level0 + level0) / 2
        dvs = self.dvs
        t_end = t_start + self._offs_us[-1]
        nz = dvs.prepare(t_start, t_end, n_sub)
        iv[T.IV_VALVES] = self.valves
        iv[T.IV_NZ_I] = dvs.nz_i
        iv[T.IV_BUTTONS] = self.buttons
        self.tick_index += 1
        t0 = self.t0_ns + int(round(t_start * 1000))
        t1 = self.t0_ns + int(round(self.t_us * 1000))
        iv[T.IV_T1_NS] = t1
        fv[T.FV_T_START] = t_start
        fv[T.FV_LEVEL] = level0
        fv[T.FV_SHOT] = dvs.noise_rate_hz(light_mean)[1]
        fv[T.FV_NEW_LEVEL] = light.level
        truth = sink.truth_record()
        mech = self.mech
        _, n, lost, bounces = T.tick_kernel(
            mech.state, mech.vt, mech.packed, self._traj, self._offs_us, samp, dvs.maps,
            dvs.last_t, dvs.sc_t, dvs.sc_x, dvs.sc_y, dvs.sc_p, dvs.sc_l, *nz, self._hist, truth,
            iv, fv, self._fp)
        dvs.nz_i = int(iv[T.IV_NZ_I])
        dvs.lost += lost
        mech.bounces += bounces
        ev, lab = sink.event_room(n)
        dvs.assemble(n, ev, lab)
        frames = []
        if self.frame_cam is not None and self._frame_due_us <= self.t_us:
            frames = self._frames(sink)
        return TickResult(t0, t1, n, ev, lab, truth, frames)

    def run(self, duration_s: float, valves: Callable[[float], int] | None = None,
            light: Callable[[float], bool] | None = None) -> Iterator[Tick]:
        """Ticks for duration_s of plant time; valves(t)/light(t) (t in s) drive the outputs
        (e.g. a cn_io ValveSequencer's step); without them the current outputs stay."""
        for _ in range(int(round(duration_s / self.config.tick_s))):
            t = self.t_us * 1e-6
            if valves is not None or light is not None:
                self.set_outputs(valves(t) if valves is not None else self.valves,
                                 light(t) if light is not None else self.light.output)
            yield self.step()

    # --- outputs -----------------------------------------------------------------------------
    def _frame_times(self, index: int) -> tuple[float, float]:
        """Exposure start and end of frame `index`, plant µs."""
        p = self.config.frame
        t_f = index * 1e6 / p.fps
        return t_f, t_f + p.exposure_s * 1e6

    def _frames(self, sink: TickSink) -> list[tuple[np.ndarray, np.ndarray]]:
        cam = self.frame_cam
        p = cam.p
        out = []
        while True:
            t_f, t_e = self._frame_times(self._next_frame)
            if t_e > self.t_us:
                self._frame_due_us = t_e
                return out
            bufs = sink.frame_buffers()
            if bufs is None:  # nobody reads it: the camera only keeps its noise stream in step
                cam.skip()
                self._next_frame += 1
                continue
            h = self._hist
            ts = t_f + (np.arange(p.blur_samples) + 0.5) * (t_e - t_f) / p.blur_samples
            bx = np.interp(ts, h[:, 0], h[:, 1])
            by = np.interp(ts, h[:, 0], h[:, 2])
            lev = float(np.interp(ts, h[:, 0], h[:, 3]).mean())
            meta, img = bufs
            cam.render(bx, by, float(self.light.illumination(lev)), out=img)
            meta["t_start_ns"] = self.t0_ns + int(round(t_f * 1000))
            meta["t_end_ns"] = self.t0_ns + int(round(t_e * 1000))
            meta["index"] = self._next_frame
            meta["light"] = 1 if lev > 0.5 else 0
            out.append((meta, img))
            self._next_frame += 1


def warm_up() -> None:
    """Load (or compile) every numba kernel before a real-time loop starts its clock."""
    p = Plant(seed=0, config=PlantConfig(ball_start_v_mm_s=(300.0, 0.0)))
    for _ in p.run(0.02, light=lambda t: t < 0.01):
        pass
