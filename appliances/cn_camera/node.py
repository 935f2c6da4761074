"""The camera CN's application: zenoh event batches → LDSI → tracker → TPDO objects.

Threads: zenoh delivers ``cell/plant/events`` samples on its own threads; :meth:`CameraApp.
on_message` only appends the decoded batch to a bounded inbox (overflow counted). All work runs
in the node's thread, in :meth:`CameraApp.step` (the device's application step, which
``run_cn`` calls after every poll of the CN), one LDSI + tracker call per zenoh sample, so the OD, the filter state and
the SDO server (which also runs in the node's thread) never race.

When: the CN answers its PReq with a PRes it built beforehand, so work done between the SoC and
our PReq would delay the PRes. The CN's own rule holds the work back in that window (bounded by
half a cycle, in case the PReq never comes: ControlledNode.app_may_run, which also keeps the
inbox's eventfd from waking the loop meanwhile) and lets it run right after the PRes has left;
outside the cyclic states (no PReq expected) the work runs whenever the node wakes. After a
step that changed the TPDO objects, the device re-packs the PRes at once (:class:`CameraNode`),
so a position leaves with the very next PRes.

Parameters: the OD entries of :mod:`appliances.cn_camera.params` call ``Ldsi.set_params`` /
``Tracker.set_params`` from their write hooks, i.e. inside the SDO transfer, in the node's
thread: the next batch is filtered with them. Writing LDSI_Preset_U8 writes all nine LDSI entries.
"""
from __future__ import annotations

import collections
import dataclasses
import logging
import os
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np

from appliances.cn_camera import params as P
from appliances.cn_camera.ldsi import Ldsi, warm_up as ldsi_warm_up
from appliances.cn_camera.process_data import (
    BALL_SCALE,
    BALL_X,
    BALL_Y,
    ENABLE,
    EVENTS_IN,
    EVENTS_OUT,
    RESET,
    STAMP,
    VALID,
)
from appliances.cn_camera.hotpixel import HotPixelMask
from appliances.cn_camera.tracker import RAW_QUIET_US, Tracker, TrackerParams
from appliances.common.bus import BusSubscriber, Key, Message, StreamStats
from appliances.common.events import EVENT_DTYPE
from appliances.common.geometry import EVENT_CAMERA
from appliances.common.npzfile import save_npz
from epl.clock import mono_ns, now_ns
from epl.dll.ring import SampleRing
from epl.constants import NMTState as S
from epl.constants import SdoAbortCode as A
from epl.device import CnAppHooks, CnDevice
from epl.od import ObjectDictionary
from epl.sdo.errors import SdoAbortError

if TYPE_CHECKING:
    from appliances.common.cn_appliance import CnContext

log = logging.getLogger("cn_camera")

#: inbox bound: 1000 samples = 1 s of the plant's 1 ms ticks; beyond it the newest are dropped
MAX_PENDING = 1000
#: per-batch cost samples kept for the figures (ring buffer); live figures cover this many
COST_RING = 4096
#: delivered positions whose latency parts are kept: as many as the panel keeps of their
#: total (appliances/mn_panel/latency.py RING), so a run's breakdown and total cover the same
#: positions; the live status summarises the newest COST_RING of them
LAT_RING = 1 << 15
#: the algorithm's stages, timed apart from the node's bus and POWERLINK work
STAGES = ("hot_pixel_mask", "ldsi", "tracker")
#: a delivered position's latency, in the order it accrues (docs/bench_ldsi.md):
#: plant_batching: its stamp (newest event used) -> the plant sent the batch (a sensor packet);
#: bus: sent -> the camera's zenoh callback; camera: callback -> position in the TPDO objects
#: (inbox wait + filter + tracker); wait_for_preq: -> the next PReq, which takes the PRes out
LATENCY_PARTS = ("plant_batching", "bus", "camera", "wait_for_preq")
_U32 = 0xFFFF_FFFF
_CYCLIC = frozenset({S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE, S.OPERATIONAL})


def _key(v) -> tuple[int, int]:
    return (v.index, v.sub)


K_ENABLE, K_RESET = _key(ENABLE), _key(RESET)
K_STAMP, K_X, K_Y = _key(STAMP), _key(BALL_X), _key(BALL_Y)
K_IN, K_OUT, K_VALID = _key(EVENTS_IN), _key(EVENTS_OUT), _key(VALID)


@dataclass
class AppCounters:
    """What the application did (the status record 0x2030 mirrors most of it)."""

    batches: int = 0
    events_in: int = 0
    events_out: int = 0
    positions: int = 0
    overflow: int = 0
    resets: int = 0
    param_writes: int = 0
    held_back: int = 0  # steps deferred because our PReq was due
    delivered: int = 0  # new positions written to the TPDO objects (one per batch at most)
    #: per batch: its cost (LDSI + tracker + process image) and its newest event's age, ns
    cost: SampleRing = field(default_factory=lambda: SampleRing(COST_RING), repr=False)
    age: SampleRing = field(default_factory=lambda: SampleRing(COST_RING), repr=False)
    #: the algorithm's own cost: thread CPU time of mask + LDSI + tracker, and each stage's
    #: share of it (wall time inside the stage: perf_counter, cheap; the CPU clock is not)
    algo_cpu_ns: int = 0
    stage_ns: dict[str, int] = field(default_factory=lambda: dict.fromkeys(STAGES, 0))
    #: where a delivered position's latency goes, per position (rings of LAT_RING, ns)
    lat: dict[str, SampleRing] = field(default_factory=lambda: {
        k: SampleRing(LAT_RING) for k in LATENCY_PARTS}, repr=False)
    #: when each of those positions' PRes left (CLOCK_REALTIME ns): the self-score's window
    lat_t: SampleRing = field(default_factory=lambda: SampleRing(LAT_RING), repr=False)


class CameraApp:
    """LDSI + tracker bound to the camera's object dictionary."""

    def __init__(self, od: ObjectDictionary, *, width: int = EVENT_CAMERA.width,
                 height: int = EVENT_CAMERA.height,
                 clock_ns: Callable[[], int] = now_ns) -> None:
        self.od = od
        self.values = od.values  # the process image: the TPDO plan reads it directly
        self.clock_ns = clock_ns
        self.ldsi = Ldsi(P.ldsi_params(od), width, height)
        self.tracker = Tracker(params=P.tracker_params(od))
        self.hot = HotPixelMask(width, height, int(self.values[(P.HOT_LEARN_INDEX, 0)]),
                                int(self.values[(P.HOT_MIN_HZ_INDEX, 0)]))
        self.counters = AppCounters()
        self._started = time.monotonic()
        #: the subscriber's stream counters (set by whoever subscribes; mirrored into 0x2030)
        self.bus_stats: StreamStats | None = None
        self._inbox: collections.deque[tuple[np.ndarray, int, int]] = collections.deque()
        self._unsent: tuple[int, int, int, int] | None = None  # a position not yet in a PRes
        #: readable while batches wait: the node's thread wakes on it (Transport.wake_fds), so
        #: a batch is filtered when it arrives, not at the next PReq (a cycle later)
        self.wake_fd = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC)
        self._reset_seen = self.values[K_RESET]
        self._timeout_ns = int(self.values[(P.VALID_TIMEOUT_INDEX, 0)]) * 1000
        for index in P.LDSI_INDEX.values():
            od.on_write(index, 0, self._on_ldsi_write)
        od.on_write(P.PRESET_INDEX, 0, self._on_preset_write)
        for index in P.TRACKER_INDEX.values():
            od.on_write(index, 0, self._on_tracker_write)
        od.on_write(P.VALID_TIMEOUT_INDEX, 0, self._on_timeout_write)
        od.on_write(P.HOT_LEARN_INDEX, 0, self._on_hot_write)
        od.on_write(P.HOT_MIN_HZ_INDEX, 0, self._on_hot_write)

    # -- zenoh side (any thread) ---------------------------------------------------------
    def on_message(self, msg: Message) -> None:
        """BusSubscriber callback: hand the batch to the node thread, never block."""
        if len(self._inbox) >= MAX_PENDING:
            self.counters.overflow += 1
            return
        self._inbox.append((msg["events"], msg.t_sent_ns, self.clock_ns()))
        os.eventfd_write(self.wake_fd, 1)

    @property
    def pending(self) -> int:
        return len(self._inbox)

    # -- parameter hooks (node thread, inside the SDO transfer) --------------------------
    def _on_ldsi_write(self, index: int, sub: int, value: int) -> None:
        try:
            self.ldsi.set_params(P.ldsi_params(self.od))
        except ValueError as exc:  # the OD limits make this unreachable; refuse, never crash
            raise SdoAbortError(A.VALUE_RANGE_EXCEEDED, str(exc)) from None
        self.counters.param_writes += 1

    def _on_preset_write(self, index: int, sub: int, value: int) -> None:
        P.write_preset(self.od, int(value))

    def _on_tracker_write(self, index: int, sub: int, value: int) -> None:
        try:
            self.tracker.set_params(P.tracker_params(self.od))
        except ValueError as exc:
            raise SdoAbortError(A.VALUE_RANGE_EXCEEDED, str(exc)) from None
        self.counters.param_writes += 1

    def _on_hot_write(self, index: int, sub: int, value: int) -> None:
        self.hot.learn_ms = int(self.values[(P.HOT_LEARN_INDEX, 0)])
        self.hot.min_hz = int(self.values[(P.HOT_MIN_HZ_INDEX, 0)])
        self.hot.restart()  # learn again, with the new figures
        self.counters.param_writes += 1

    def _on_timeout_write(self, index: int, sub: int, value: int) -> None:
        self._timeout_ns = int(value) * 1000

    # -- the work (node thread) ----------------------------------------------------------
    def step(self) -> bool:
        """Process every batch waiting, refresh the valid flag; True if the TPDO objects
        changed (so the caller re-packs the PRes)."""
        v = self.values
        changed = False
        if v[K_RESET] != self._reset_seen:
            self._reset_seen = v[K_RESET]
            self.reset()
            changed = True
        inbox = self._inbox
        # the eventfd is read before the inbox is drained (a later batch wakes us again), and
        # read even when the inbox is empty: a batch that arrived between the drain and its
        # writer's eventfd_write left it readable with nothing to do, and kept the loop awake
        try:
            os.eventfd_read(self.wake_fd)
        except BlockingIOError:
            pass
        if inbox:
            changed = True
            while inbox:
                self.process(*inbox.popleft())
            self._mirror_status()
        stamp = v[K_STAMP]
        valid = 1 if (v[K_ENABLE] and stamp and self.clock_ns() - stamp <= self._timeout_ns) \
            else 0
        if v[K_VALID] != valid:
            v[K_VALID] = valid
            changed = True
        return changed

    def process(self, events: np.ndarray, sent_ns: int = 0, received_ns: int = 0) -> None:
        """One zenoh sample: mask, LDSI, tracker, process image. Its cost goes into the ring,
        its CPU time into algo_cpu_ns; sent_ns / received_ns (the bus message's send time and
        when the callback had it) give a delivered position's latency parts."""
        t0 = time.perf_counter_ns()
        c, v = self.counters, self.values
        c.batches += 1
        c.events_in += len(events)
        v[K_IN] = c.events_in & _U32
        if v[K_ENABLE] and len(events):
            cpu0 = time.thread_time_ns()
            masked = self.hot(events)
            t1 = time.perf_counter_ns()
            out = self.ldsi.process(masked)
            t2 = time.perf_counter_ns()
            pos = self.tracker.positions(out, masked)
            t3 = time.perf_counter_ns()
            c.algo_cpu_ns += time.thread_time_ns() - cpu0
            st = c.stage_ns
            st["hot_pixel_mask"] += t1 - t0
            st["ldsi"] += t2 - t1
            st["tracker"] += t3 - t2
            c.events_out += len(out)
            v[K_OUT] = c.events_out & _U32
            if len(pos):
                c.positions += len(pos)
                last = pos[-1]
                if self.tracker.subpixel:
                    v[K_X] = round(float(last["cx"]) * BALL_SCALE)
                    v[K_Y] = round(float(last["cy"]) * BALL_SCALE)
                else:
                    v[K_X] = int(last["x"]) * BALL_SCALE
                    v[K_Y] = int(last["y"]) * BALL_SCALE
                stamp = int(last["t"]) * 1000
                if stamp != v[K_STAMP]:
                    c.delivered += 1
                    if sent_ns and received_ns:
                        self._unsent = (stamp, sent_ns, received_ns, self.clock_ns())
                v[K_STAMP] = stamp
        c.cost.append(time.perf_counter_ns() - t0)
        if len(events):
            # how old the newest event is when the CN gets to it (plant lag + bus + queue)
            c.age.append(self.clock_ns() - int(events["t"][-1]) * 1000)

    def pres_sent(self) -> None:
        """Our PReq came, so the PRes carrying the last position has left: its latency parts
        are complete (called from the node's step after each PReq)."""
        u = self._unsent
        if u is None:
            return
        self._unsent = None
        stamp, sent, received, done = u
        c = self.counters
        lat = c.lat
        lat["plant_batching"].append(sent - stamp)
        lat["bus"].append(received - sent)
        lat["camera"].append(done - received)
        now = self.clock_ns()
        lat["wait_for_preq"].append(now - done)
        c.lat_t.append(now)

    def reset(self) -> None:
        """As after power-up: potentials, tracker window and position (counters keep going)."""
        self.ldsi.reset()
        self.tracker.reset()
        v = self.values
        v[K_STAMP] = v[K_X] = v[K_Y] = 0
        v[K_VALID] = 0
        self.counters.resets += 1

    def on_transition(self, tr) -> None:
        """NMT reset of the application (e.g. the MN rebooting a lost CN): the filter starts
        afresh; the parameters stay (as if stored, DS 301 0x1010), the MN may rewrite them."""
        if tr.new == S.NMT_GS_RESET_APPLICATION:
            self.reset()

    def _mirror_status(self) -> None:
        v, c = self.values, self.counters
        s = self.bus_stats
        if s is not None:
            v[P.STATUS_KEYS["BusReceived_U32"]] = s.received & _U32
            v[P.STATUS_KEYS["BusGaps_U32"]] = s.gaps & _U32
            v[P.STATUS_KEYS["BusReorders_U32"]] = s.reorders & _U32
            v[P.STATUS_KEYS["BusRestarts_U32"]] = s.restarts & _U32
            v[P.STATUS_KEYS["BusMalformed_U32"]] = s.malformed & _U32
        v[P.STATUS_KEYS["InboxOverflow_U32"]] = c.overflow & _U32
        v[P.STATUS_KEYS["EventsOutside_U32"]] = self.ldsi.stats.outside & _U32
        v[P.STATUS_KEYS["Positions_U32"]] = c.positions & _U32
        v[P.STATUS_KEYS["HotPixels_U32"]] = self.hot.masked & _U32

    # -- figures -------------------------------------------------------------------------
    def cost_us(self, which: str = "cost") -> dict[str, float]:
        """Cost per batch (LDSI + tracker + process image; ``which="cost"``) or age of a batch's
        newest event when processed (``"age"``) over the last COST_RING samples, µs."""
        c = self.counters
        return getattr(c, which).summary()

    def latency_parts_us(self, final: bool = False) -> dict[str, dict[str, float]]:
        """Each part of a delivered position's latency (LATENCY_PARTS), µs: over the newest
        COST_RING positions, or (``final``, a run's last status) over all LAT_RING kept."""
        c = self.counters
        window = LAT_RING if final else COST_RING
        return {k: c.lat[k].summary(window) for k in LATENCY_PARTS}

    def save_samples(self, path: str) -> None:
        """The delivered positions' latency parts (ns) and when each PRes left (``t_ns``),
        oldest first, as an .npz: the self-score summarises them over its own window."""
        c = self.counters
        save_npz(path, t_ns=c.lat_t.newest(), **{k: c.lat[k].newest() for k in LATENCY_PARTS})

    def algorithm(self) -> dict:
        """The algorithm's own cost (mask + LDSI + tracker), apart from the node's bus and
        POWERLINK work: CPU ns in total, per position delivered, and each stage's share."""
        c = self.counters
        wall = sum(c.stage_ns.values())
        return {"cpu_ns": c.algo_cpu_ns, "positions_delivered": c.delivered,
                "cpu_us_per_position": (c.algo_cpu_ns / 1000 / c.delivered) if c.delivered
                else None,
                "stage_share": {k: (v / wall if wall else None) for k, v in c.stage_ns.items()}}

    def snapshot(self, final: bool = False) -> dict:
        """The figures for ``cn_camera.app.json`` (status thread); ``final``: the run's last."""
        c = self.counters
        return {"batches": c.batches, "events_in": c.events_in, "events_out": c.events_out,
                "positions": c.positions, "positions_delivered": c.delivered,
                "overflow": c.overflow, "resets": c.resets,
                "param_writes": c.param_writes, "held_back": c.held_back,
                "pending": self.pending, "valid": int(self.values[K_VALID]),
                "ball_px": [self.values[K_X] / BALL_SCALE, self.values[K_Y] / BALL_SCALE],
                "ldsi": {n: getattr(self.ldsi.params, n) for n in P.LDSI_ORDER},
                "tracker": dataclasses.asdict(self.tracker.params),
                "hot_pixels": {"learning": self.hot.learning, "masked": self.hot.hot_pixels,
                               "dropped": self.hot.dropped},
                "bus": None if self.bus_stats is None else {
                    "received": self.bus_stats.received, "gaps": self.bus_stats.gaps,
                    "malformed": self.bus_stats.malformed},
                "uptime_s": time.monotonic() - self._started,
                "batch_cost_us": self.cost_us("cost"),
                "batch_age_us": self.cost_us("age"),
                "algorithm": self.algorithm(),
                "latency_parts_us": self.latency_parts_us(final)}


class CyclePhase:
    """When the application may work without delaying the CN's PRes: the CN's own rule
    (ControlledNode.app_may_run, which the device's step applies too, so the two never
    disagree: a second rule of its own kept the loop spinning on the inbox's eventfd), and
    whether our PRes left since the last step (the latency parts' "wait for PReq")."""

    def __init__(self, cn) -> None:
        self.cn = cn
        self._preq = cn.counters.preq_received
        #: set when may_work() saw a new PReq (our PRes left); the caller clears it
        self.pres_left = False

    def may_work(self) -> bool:
        preq = self.cn.counters.preq_received
        if preq != self._preq:
            self._preq = preq
            self.pres_left = True
        return self.cn.app_may_run()


class CameraNode:
    """The camera CN's application (appliances.common.cn_appliance.CnApplication): the
    CameraApp on its device, its step held back by :class:`CyclePhase`, its NMT listener and
    its inbox's eventfd, which wakes the node's loop.

    After a step that changed the TPDO objects the device re-packs the PRes at once: the CN
    sends the PRes it built beforehand, so without this a position would wait for one more PReq.
    """

    def __init__(self, device: CnDevice, app: CameraApp) -> None:
        self.app = app
        self.phase = CyclePhase(device.cn)
        self._closing: tuple[Callable[[], None], ...] = ()

    @classmethod
    def on_bus(cls, ctx: "CnContext") -> "CameraNode":
        """The camera in the cell: the plant's events subscribed on the appliance's session."""
        app = CameraApp(ctx.od)
        sub = BusSubscriber(ctx.session, Key.EVENTS, app.on_message)
        app.bus_stats = sub.stats
        log.info("cn_camera: LDSI %s", app.ldsi.params)
        node = cls(ctx.device, app)
        node._closing = (sub.close,)
        return node

    def app_hooks(self) -> CnAppHooks:
        return CnAppHooks(step=self.step, on_transition=self.app.on_transition,
                          wake_fds=(self.app.wake_fd,))

    def step(self) -> bool:
        phase = self.phase
        if not phase.may_work():
            self.app.counters.held_back += 1
            return False
        if phase.pres_left:
            phase.pres_left = False
            self.app.pres_sent()
        return self.app.step()

    def snapshot(self, final: bool = False) -> dict:
        return self.app.snapshot(final)

    def save_samples(self, path: str) -> None:
        self.app.save_samples(path)

    def close(self) -> None:
        for fn in self._closing:
            fn()
        log.info("cn_camera: %s", {k: v for k, v in self.app.snapshot().items() if k != "ldsi"})


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel a batch can reach, before the loop.

    A kernel first compiled in the loop holds the node's thread for seconds (the fresh
    tracker's four kernels take ~5 s on two cores): the CN misses its PReqs and the MN drops
    it. So each path runs here once on a batch that reaches its kernel (the fresh tracker
    returns early on an empty batch), for both tracker modes and both kinds of input.
    """
    ldsi_warm_up()  # LDSI's paths, writable and read-only
    ev = np.zeros(16, dtype=EVENT_DTYPE)
    ev["x"], ev["y"], ev["t"] = 3 + np.arange(16) % 3, 3 + np.arange(16) // 6, np.arange(16)
    # batches decoded from zenoh are read-only views of the payload: numba compiles (and
    # caches) a separate specialisation for those, which would stall the first real batch
    frozen = np.frombuffer(ev.tobytes(), dtype=EVENT_DTYPE)
    filt = Ldsi(width=8, height=8)
    later = ev.copy()
    later["t"] += RAW_QUIET_US + 1_000
    raws = ((ev, later), (frozen, np.frombuffer(later.tobytes(), dtype=EVENT_DTYPE)))
    for mode in (0, 1):  # the paper's windows, the fresh events (the node's default)
        params = TrackerParams(window=2, radius=1, min_neighbours=1, mode=mode,
                               raw_min_neighbours=1)
        for batch in (ev, frozen, filt.process(frozen)):
            for raw, quiet in raws:  # the mask passes zenoh's read-only batches through
                t = Tracker(params=params)
                t.positions(batch, raw)  # an estimate: the slowing ball's ring listens
                t.positions(batch[:0], quiet)  # LDSI quiet: the slowing ball's estimate
    # the hot-pixel mask's two kernels, learning then masking: the masking kernel runs only
    # once a hot pixel was found, so one pixel fires alone in the learning batch (missed
    # here, it was loaded in the loop when the cell's mask finished learning: 3-5 ms held)
    hot = ev.copy()
    hot["x"], hot["y"] = 6, 6
    late = ev.copy()
    late["t"] += 10_000
    # and each on a batch of one event too: a one-element field view is C-contiguous, which
    # numba compiles apart from the strided one (a quiet tick sends one event; compiled in the
    # loop on a first run, with a cold cache, it got the camera dropped twice in its first 3 s)
    for kind in (np.copy, lambda a: np.frombuffer(a.tobytes(), dtype=EVENT_DTYPE)):
        mask = HotPixelMask(8, 8, learn_ms=1)
        mask(kind(hot[:1]))
        mask(kind(hot))
        mask(kind(late))
        mask(kind(late))
        mask(kind(late[:1]))
        assert mask.masked, "warm_up: the mask found no hot pixel"
