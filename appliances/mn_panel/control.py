"""The panel's control loop: ball position from the selected source -> IK -> drive targets.

Runs in the MN device's ``on_process_data`` hook (epl.device.MnAppHooks), once per cycle,
after the CNs' PRes data is in the mirror objects and before the PReqs are packed (paper III-A/III-D: the Power Panel picks
the source, converts to millimetres, solves the IK and sends both axis targets every cycle).

Per cycle, as a precompiled plan (every key looked up by name once, at construction):

1. the selected source (0x2000/1): event camera (its TPDO mirror: pixel fixed point, stamp,
   valid), frame camera (the Modbus server's ``latest_position()``), manual (0x2000/2,3 µm) or
   home (the parked pose, table centre);
2. its age against MaxAge (0x2000/7,8): stale or missing -> the last good target is held and
   the reason reported (LastError_U8, StaleCycles_U32);
3. a NEW sample (a stamp not used before) -> pixels to table mm (event camera calibration),
   the IK; a point the IK refuses (ValueError) is counted and reported and NEVER sent: the last
   good target stays;
4. both axes' controlwords from the CiA 402 masters (enable sequence, homing, fault reset) and
   their targets (drive bus units, µrad) with SensorStamp_U64 = the stamp of the data the
   target came from, into the drive's RPDO mirror: with MotionMode_U8 = CYCLIC (the default)
   the set positions of the panel's generator (motion.py) in cyclic synchronous position mode,
   with PROFILE each sample's IK as a profile position target; until an axis is enabled, homed
   and in that mode its target is its actual position, so enabling never jumps;
5. cn_io: path, speed, light and the reset acknowledgement pulse from 0x2000, its safety state
   and inputs into 0x2002 for the HMI.

Cost: a few dict reads and writes per cycle plus, on a new sample, ~1 µs calibration and
~5-10 µs IK (measured by ``eplcell bench panel``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping, Protocol

from appliances.cn_drive.process_data import from_units, to_units
from appliances.common.geometry import BALL_RADIUS_MM, TABLE_X_MM, TABLE_Y_MM
from appliances.common.modbus_map import BlobStatus
from appliances.mn_panel.calibration import PixelToTable
from appliances.mn_panel.drive_master import CSP, PP, AxisMaster
from appliances.mn_panel.kinematics import Kinematics
from appliances.mn_panel.latency import LatencyRecorder
from appliances.mn_panel.motion import SetpointGenerator
from appliances.mn_panel.objects import Motion, PanelError, Source, cmd_key, status_key
from appliances.mn_panel.peers import Peer
from epl.clock import now_ns
from epl.od import ObjectDictionary

#: the set-point generator's step is the time since the previous cycle, within these (s)
MIN_DT_S, MAX_DT_S = 1e-4, 0.05
_CYCLE_LEN = (0x1006, 0)  # NMT_CycleLen_U32, µs
#: per source, for the set-point generator: the samples' scatter (mm: the event path's
#: estimates ~0.3 px, the frame path's blob centres, docs/bench_vision.md; manual and home
#: exact), how often one comes while the ball moves (s, at least the cycle: the tracker
#: about every cycle, the frame path at 64 fps; manual and home are no moving ball) and
#: whether it is an estimate, which can be an outlier (manual and home are asked for)
SAMPLES = {Source.EVENT: (1.0, 0.002, True), Source.FRAME: (0.4, 0.016, True),
           Source.MANUAL: (0.01, 0.0, False), Source.HOME: (0.01, 0.0, False)}
#: cycles the reset acknowledgement stays 1 in cn_io's PReq (a clean edge for its PLC program)
RESET_PULSE_CYCLES = 20
#: camera module constants giving the pixel fixed point: pixels per LSB, or LSBs per pixel
PX_PER_LSB_NAMES = ("PX_PER_UNIT",)
LSB_PER_PX_NAMES = ("BALL_SCALE",)
_OK = int(BlobStatus.OK)  # an int: compared every cycle
_I32 = (-0x8000_0000, 0x7FFF_FFFF)


class FrameFix(Protocol):
    """What the frame path gives (appliances.mn_panel.modbus_server.VisionFix)."""

    x_mm: float
    y_mm: float
    frame_ts_ns: int
    status: int
    received_ns: int


FrameSource = Callable[[], "FrameFix | None"]


def camera_px_per_unit(peer: Peer) -> float:
    """Pixels per LSB of the camera's BallX/BallY (cn_camera.process_data.BALL_SCALE: 16/px)."""
    for n in PX_PER_LSB_NAMES:
        if n in peer.attrs:
            return float(peer.attrs[n])  # type: ignore[arg-type]
    for n in LSB_PER_PX_NAMES:
        if n in peer.attrs:
            return 1.0 / float(peer.attrs[n])  # type: ignore[arg-type]
    raise KeyError(f"{peer.name}: its process_data declares none of "
                   f"{PX_PER_LSB_NAMES + LSB_PER_PX_NAMES}: the panel cannot scale the ball")


def _clip_i32(v: int) -> int:
    return _I32[0] if v < _I32[0] else _I32[1] if v > _I32[1] else v


def onto_table(x: float, y: float, r: float = BALL_RADIUS_MM) -> tuple[float, float]:
    """A ball estimate (table mm) brought onto where a ball's centre can be: one radius inside
    the walls.

    An estimate at most one radius beyond that is the tracker's error (a fit on the wrong side
    of a short arc, a ball against a wall): the nearest possible centre is closer to the true
    one than the estimate, whatever the error (the true centre is in that rectangle), so it is
    taken. Farther out it is no estimate of this ball and is left as it is, for the workspace
    check to refuse or not.
    """
    cx = min(max(x, r), TABLE_X_MM - r)
    cy = min(max(y, r), TABLE_Y_MM - r)
    if (cx - x) ** 2 + (cy - y) ** 2 > r * r:
        return x, y
    return cx, cy


@dataclass
class LoopCounters:
    cycles: int = 0
    samples_used: int = 0
    stale_cycles: int = 0
    no_data_cycles: int = 0
    out_of_workspace: int = 0
    source_changes: int = 0
    by_error: dict[str, int] = field(default_factory=dict)


class PanelLoop:
    """One instance per MN; ``step()`` is the on_process_data callback."""

    def __init__(self, od: ObjectDictionary, peers: Mapping[str, Peer], kin: Kinematics, *,
                 frame_source: FrameSource | None = None,
                 event_arrival_ns: Callable[[], int] | None = None,
                 latency: LatencyRecorder | None = None,
                 preq_sent_ns: Callable[[], int] | None = None,
                 pixel_to_table: PixelToTable | None = None,
                 home_xy_mm: tuple[float, float] = (TABLE_X_MM / 2, TABLE_Y_MM / 2),
                 clock: Callable[[], int] = now_ns) -> None:
        self.od, self.values, self.kin = od, od.values, kin
        self.frame_source = frame_source
        self.event_arrival_ns = event_arrival_ns or (lambda: 0)
        self.latency = latency or LatencyRecorder()
        #: when the MN handed the drive its last PReq (CnView.preq_t_ns): the latency's end
        self.preq_sent_ns = preq_sent_ns
        self.p2t = pixel_to_table or PixelToTable.for_camera()
        self.home_xy = home_xy_mm
        self.clock = clock
        self.counters = LoopCounters()
        self.axes = (AxisMaster(), AxisMaster())
        #: the set positions in CSP (MotionMode_U8 = CYCLIC)
        r = BALL_RADIUS_MM
        self.motion = SetpointGenerator(kin, bounds=(r, TABLE_X_MM - r, r, TABLE_Y_MM - r))
        self.last_error = PanelError.NONE
        self.last_error_text = ""
        # -- the plan: every key once -------------------------------------------------------
        c = {n: cmd_key(n) for n in ("Source_U8", "ManualX_I32", "ManualY_I32", "Path_U8",
                                      "Speed_U8", "Light_U8", "MaxAgeEvent_U32",
                                      "MaxAgeFrame_U32", "ResetAck_U8", "DriveEnable_U8",
                                      "FaultReset_U8", "MotionMode_U8")}
        self.k_cmd = c
        self.k_st = {n: status_key(n) for n in (
            "ActiveSource_U8", "TargetX_I32", "TargetY_I32", "TargetAxis1_I32",
            "TargetAxis2_I32", "SensorStamp_U64", "LastError_U8", "OutOfWorkspace_U32",
            "StaleCycles_U32", "SamplesUsed_U32", "DriveState1_U8", "DriveState2_U8",
            "SafetyState_U8", "Inputs_U8", "DriveHomed_U8", "FaultResets_U32")}
        cam, drv, io = peers.get("cn_camera"), peers["cn_drive"], peers.get("cn_io")
        self.cam = {r: cam.key(r) for r in ("x", "y", "stamp", "valid")} if cam else None
        self.cam_scale = camera_px_per_unit(cam) if cam else 0.0
        self.drv = {r: drv.key(r) for r in ("cw1", "cw2", "mode1", "mode2", "target1",
                                             "target2", "stamp", "sw1", "sw2", "display1",
                                             "display2", "pos1", "pos2")}
        self.io = ({r: io.key(r) for r in ("path", "speed", "light", "reset_ack", "inputs",
                                          "safety")} if io else None)
        kd, ks = self.drv, self.k_st
        self._axis_plan = tuple(
            (i, self.axes[i], kd[f"cw{n}"], kd[f"mode{n}"], kd[f"target{n}"], kd[f"sw{n}"],
             kd[f"display{n}"], kd[f"pos{n}"], ks[f"DriveState{n}_U8"])
            for i, n in ((0, 1), (1, 2)))
        # -- state ----------------------------------------------------------------------------
        self._source = -1
        self._used_stamp = -1  # stamp (or manual position) of the last sample taken
        self._seen_frame = False
        self._good: tuple[int, int] | None = None  # last good target, drive units
        self._good_stamp = 0
        self._hold: list[int | None] = [None, None]  # per axis: position held until ready
        self._reset_left = 0
        self._manual_stamp = clock()
        self._last_step = 0  # clock() of the previous step: the generator's dt
        od.on_write(*c["ManualX_I32"], self._on_manual)
        od.on_write(*c["ManualY_I32"], self._on_manual)

    def _on_manual(self, index: int, sub: int, value: object) -> None:
        self._manual_stamp = self.clock()  # a manual target's "sensor" time: when it was set

    # -- the cycle ----------------------------------------------------------------------------
    def step(self) -> None:
        if self.preq_sent_ns is not None:
            self.latency.settle(self.preq_sent_ns())
        v, kc = self.values, self.k_cmd
        now = self.clock()
        cycle_s = v[_CYCLE_LEN] * 1e-6
        cn = self.counters
        cn.cycles += 1
        src = v[kc["Source_U8"]]
        if src != self._source:
            self._source = src
            self._used_stamp = -1
            cn.source_changes += 1
        sample = None
        err = PanelError.NONE
        if src == Source.EVENT:
            k = self.cam
            if k is None:
                err = PanelError.NO_DATA
            else:
                stamp = v[k["stamp"]]
                if (k["valid"] is not None and not v[k["valid"]]) or not stamp:
                    err = PanelError.NO_DATA
                elif now - stamp > v[kc["MaxAgeEvent_U32"]] * 1000:
                    err = PanelError.STALE
                elif stamp != self._used_stamp:
                    s = self.cam_scale
                    x, y = onto_table(*self.p2t(v[k["x"]] * s, v[k["y"]] * s))
                    sample = (x, y, stamp, self.event_arrival_ns())
        elif src == Source.FRAME:
            fix = self.frame_source() if self.frame_source is not None else None
            if fix is None:
                err = PanelError.STALE if self._seen_frame else PanelError.NO_DATA
            elif fix.status != _OK:
                err = PanelError.NO_DATA
            else:
                self._seen_frame = True
                stamp = fix.frame_ts_ns
                if now - stamp > v[kc["MaxAgeFrame_U32"]] * 1000:
                    err = PanelError.STALE
                elif stamp != self._used_stamp:
                    x, y = onto_table(fix.x_mm, fix.y_mm)
                    sample = (x, y, stamp, fix.received_ns)
        elif src == Source.MANUAL:
            stamp = self._manual_stamp
            if stamp != self._used_stamp:
                sample = (v[kc["ManualX_I32"]] / 1000.0, v[kc["ManualY_I32"]] / 1000.0, stamp, 0)
        elif self._used_stamp == -1:  # HOME: once per selection
            sample = (self.home_xy[0], self.home_xy[1], now, 0)

        ks = self.k_st
        if sample is not None:
            x, y, stamp, arrival = sample
            self._used_stamp = stamp
            try:
                xi, sigma = self.kin.inverse(x, y)
            except ValueError as exc:
                cn.out_of_workspace += 1
                err = PanelError.OUT_OF_WORKSPACE
                self.last_error_text = str(exc)
                v[ks["OutOfWorkspace_U32"]] = cn.out_of_workspace & 0xFFFF_FFFF
            else:
                self._good = (to_units(xi), to_units(sigma))
                self._good_stamp = stamp
                scatter, period, measured = SAMPLES.get(src, (1.0, 0.0, False))
                self.motion.sample(x, y, (xi, sigma), scatter, max(period, cycle_s), measured)
                cn.samples_used += 1
                v[ks["TargetX_I32"]] = _clip_i32(round(x * 1000.0))
                v[ks["TargetY_I32"]] = _clip_i32(round(y * 1000.0))
                v[ks["SamplesUsed_U32"]] = cn.samples_used & 0xFFFF_FFFF
                if src == Source.EVENT or src == Source.FRAME:
                    self.latency.pending(stamp, arrival)
        if err:
            if err == PanelError.STALE:
                cn.stale_cycles += 1
                v[ks["StaleCycles_U32"]] = cn.stale_cycles & 0xFFFF_FFFF
            elif err == PanelError.NO_DATA:
                cn.no_data_cycles += 1
            if err != self.last_error:
                self.last_error = err
                v[ks["LastError_U8"]] = int(err)
                if err != PanelError.OUT_OF_WORKSPACE:
                    self.last_error_text = err.name
        v[ks["ActiveSource_U8"]] = src
        dt = (now - self._last_step) / 1e9 if self._last_step else 1e-3
        self._last_step = now
        self._drive(v, kc, ks, MIN_DT_S if dt < MIN_DT_S else MAX_DT_S if dt > MAX_DT_S else dt,
                    cycle_s)
        if self.io is not None:
            self._io(v, kc, ks)

    def _drive(self, v: dict, kc: dict, ks: dict, dt: float, cycle_s: float) -> None:
        kd = self.drv
        enable = bool(v[kc["DriveEnable_U8"]])
        reset = bool(v[kc["FaultReset_U8"]])
        good = self._good
        homed = 0
        # CSP: this cycle's set positions from the generator; PP: the last good target
        cyclic = v[kc["MotionMode_U8"]] == Motion.CYCLIC
        if cyclic:
            setpoint = self.motion.step(dt, cycle_s)
        else:  # no set positions to make; its filter keeps the time, its axes are held below
            self.motion.idle(dt)
        follow = CSP if cyclic else PP
        for i, ax, cw_k, mode_k, tgt_k, sw_k, disp_k, pos_k, st_k in self._axis_plan:
            ax.follow = follow
            display = v[disp_k] if disp_k is not None else None
            cw, mode = ax.step(v[sw_k], display, enable, reset)
            v[cw_k] = cw
            if mode_k is not None:
                v[mode_k] = mode
            if ax.ready:
                homed |= 1 << i
            if cyclic and ax.following(display):
                self._hold[i] = None
                v[tgt_k] = to_units(setpoint[i])
            else:
                # no set positions followed: they wait where the axis is, to start there
                self.motion.hold_axis(i, from_units(v[pos_k]))
                if ax.ready and not cyclic:
                    if good is None:
                        if self._hold[i] is None:
                            self._hold[i] = v[pos_k]
                        good_i = self._hold[i]
                    else:
                        good_i = good[i]
                    v[tgt_k] = good_i
                else:  # follow the axis: enabling (or a mode change) never jumps
                    self._hold[i] = None
                    v[tgt_k] = v[pos_k]
            st = ax.state
            v[st_k] = 0xFF if st is None else int(st)
            if st is not None and st == 7 and self.last_error != PanelError.DRIVE_FAULT:
                self.last_error = PanelError.DRIVE_FAULT
                self.last_error_text = f"axis {i + 1} in FAULT"
                v[ks["LastError_U8"]] = int(PanelError.DRIVE_FAULT)
        if good is not None:
            v[ks["TargetAxis1_I32"]], v[ks["TargetAxis2_I32"]] = good
            v[kd["stamp"]] = self._good_stamp
            v[ks["SensorStamp_U64"]] = self._good_stamp
        v[ks["DriveHomed_U8"]] = homed
        v[ks["FaultResets_U32"]] = (self.axes[0].fault_resets + self.axes[1].fault_resets) \
            & 0xFFFF_FFFF

    def _io(self, v: dict, kc: dict, ks: dict) -> None:
        k = self.io
        v[k["path"]] = v[kc["Path_U8"]]
        v[k["speed"]] = v[kc["Speed_U8"]]
        if k["light"] is not None:
            v[k["light"]] = v[kc["Light_U8"]]
        if v[kc["ResetAck_U8"]]:
            v[kc["ResetAck_U8"]] = 0  # consumed: one write, one pulse
            self._reset_left = RESET_PULSE_CYCLES
        if k["reset_ack"] is not None:
            v[k["reset_ack"]] = 1 if self._reset_left else 0
        if self._reset_left:
            self._reset_left -= 1
        v[ks["Inputs_U8"]] = v[k["inputs"]]
        if k["safety"] is not None:
            v[ks["SafetyState_U8"]] = v[k["safety"]]

    # -- for the side thread --------------------------------------------------------------------
    def snapshot(self, final: bool = False) -> dict:
        """The loop's figures (side thread); ``final``: latency over the whole ring (a run's
        last status), else over the newest samples (LatencyRecorder.stats)."""
        c = self.counters
        motion = self.values[self.k_cmd["MotionMode_U8"]]
        return {"source": Source(self._source).name if self._source in tuple(Source) else None,
                "motion": Motion(motion).name if motion in tuple(Motion) else None,
                "cycles": c.cycles, "samples_used": c.samples_used,
                "stale_cycles": c.stale_cycles, "no_data_cycles": c.no_data_cycles,
                "out_of_workspace": c.out_of_workspace, "source_changes": c.source_changes,
                "last_error": self.last_error.name, "last_error_text": self.last_error_text,
                "target_units": list(self._good) if self._good else None,
                "axes": [{"state": a.state.name if a.state is not None else None,
                          "homed": a.homed, "controlword": a.cw, "mode": a.mode,
                          "fault_resets": a.fault_resets} for a in self.axes],
                "latency": self.latency.stats(final)}
