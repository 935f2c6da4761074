"""The drive CN's application: the Drive model stepped once per POWERLINK cycle.

The drive's cycle is the bus cycle (an ACOPOS synchronises its loops to the SoC):
* a valid PReq (RD set, CN OPERATIONAL: CnDevice.on_rpdo_data) steps the Drive with that
  cycle's controlwords and targets; the TPDO values it leaves in the OD go out in the next PRes;
* a cycle without one is an invalid step, noticed on the next SoC (a SoC with no valid PReq
  since the previous one), or, when no frame arrives at all (MN gone, cable cut, loss of SoC ->
  PRE_OPERATIONAL_1), on the drive's own timer every cycle; after CommandTimeoutCycles
  invalid steps the Drive quick-stops (drive.py), so both a lost PReq and the CN leaving
  OPERATIONAL stop the axes.
Every step uses dt = the real time since the previous one (CLOCK_MONOTONIC), clamped to
[1 µs, 100 ms]; the Axis splits long steps into its 1 ms loop.

A stall of this process is not a lost command: frames queued meanwhile are still valid PReqs,
and the timer only runs while no frame is being received.

STO: :class:`StoWire` is the hard-wired safe-torque-off input, the safety relay's wire
(bus.Key.STO_WIRE, its schema in common/bus.py). It is sampled once per drive step; a wire that says open, or says
nothing for StoWireTimeoutMs, is STO active (a de-energised wire is a stop).

The arm angles go to the plant (cell/drive/angles) after every step while an axis moves, and
every AnglesIdlePeriodMs while they stand; the record's t_ns is the sample time and the
message header's t_data_ns the SensorStamp_U64 of the target being followed (the sensor data
this motion came from; the sample time if there is none yet).
"""
from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING

from appliances.cn_drive import process_data as pd
from appliances.cn_drive.drive import AxisCommand, Drive, DriveConfig, DriveInputs
from appliances.cn_drive.process_data import UNITS_PER_RAD, to_units
from appliances.common import bus
from epl.clock import mono_ns, now_ns
from epl.device import CnAppHooks, CnDevice

if TYPE_CHECKING:
    from appliances.common.cn_appliance import CnContext

log = logging.getLogger("cn_drive")

MIN_DT_S, MAX_DT_S = 1e-6, 0.1
#: a cycle with no frame at all for this many cycle lengths is a missed cycle (timer step)
TIMER_SLACK = 1.5
#: at most this many timer steps at once (a long silence: the rest goes into their dt)
MAX_TIMER_STEPS = 16
_STO_WIRE = bus.SCHEMAS[bus.Key.STO_WIRE]


class StoWire:
    """The STO input: the relay's last word on the wire and when it came (thread-safe: one
    tuple assignment)."""

    def __init__(self, timeout_s: float = 0.05) -> None:
        self.timeout_ns = int(timeout_s * 1e9)
        self._last: tuple[bool, int, int] = (False, 0, 0)  # closed, mono ns, relay's t_ns
        self.samples = 0
        self.malformed = 0

    def feed(self, closed: bool, t_data_ns: int = 0) -> None:
        """One sample of the wire (zenoh's thread, or a test)."""
        self._last = (bool(closed), mono_ns(), t_data_ns)
        self.samples += 1

    def on_sample(self, sample: object) -> None:
        """zenoh subscriber callback for bus.Key.STO_WIRE."""
        try:
            msg = bus.decode(_STO_WIRE, sample.payload.to_bytes())  # type: ignore[attr-defined]
            rec = msg["relay"]
            if not len(rec):
                raise bus.PayloadError("empty")
        except bus.PayloadError:
            self.malformed += 1
            return
        self.feed(bool(rec["closed"][-1]), msg.t_data_ns)

    @property
    def last_stamp_ns(self) -> int:
        """The relay's CLOCK_REALTIME stamp of the last sample."""
        return self._last[2]

    def read(self, now_mono: int) -> tuple[bool, bool]:
        """(sto active, wire stale)."""
        closed, t, _ = self._last
        stale = t == 0 or now_mono - t > self.timeout_ns
        return (stale or not closed), stale


@dataclass
class DriveNodeStats:
    valid_steps: int = 0
    soc_missed_steps: int = 0  # a SoC came without a valid PReq in the cycle before
    timer_steps: int = 0  # no frame at all for a cycle
    angles_published: int = 0
    max_dt_ms: float = 0.0
    sto_ns: int = 0  # CLOCK_REALTIME of the step that last took torque off by STO
    sto_wire_ns: int = 0  # the relay's stamp of the wire sample seen at that step
    enable_lost_ns: int = 0  # CLOCK_REALTIME of the step where an axis last left OPERATION_ENABLED
    enable_lost_cause: str = ""
    stopped_ns: int = 0  # CLOCK_REALTIME of the first step with both axes at rest after that


class DriveNode:
    """Drive model + OD process image + STO wire + angles to the plant: the drive CN's
    application (appliances.common.cn_appliance.CnApplication) on its device.

    ``wire`` and ``publish_angles`` are the zenoh ends (:meth:`on_bus`; in memory tests a
    StoWire fed by hand and a list)."""

    def __init__(self, device: CnDevice, *, wire: StoWire | None = None,
                 publish_angles: Callable[[int, float, float, int], None] | None = None,
                 config: DriveConfig | None = None) -> None:
        P = "Drive_Parameters_REC."
        od = device.od
        self.cn = device.cn
        self._closing: tuple[Callable[[], None], ...] = ()
        self.drive = Drive(replace(config or DriveConfig(), command_timeout_cycles=int(
            od.get(P + "CommandTimeoutCycles_U16"))))
        self.wire = wire or StoWire()
        self.wire.timeout_ns = int(od.get(P + "StoWireTimeoutMs_U16")) * 1_000_000
        self.angles_idle_ns = int(od.get(P + "AnglesIdlePeriodMs_U16")) * 1_000_000
        self._publish = publish_angles  # fn(t_ns, motor1_rad, motor2_rad, stamp_ns)
        self.stats = DriveNodeStats()
        self.v = od.values  # process image (cyclic path)
        k = pd.LAYOUT.keys()
        self._k_cmd = tuple((k[f"ControlWord{n}_U16"], k[f"ModesOfOperation{n}_I8"],
                             k[f"TargetPosition{n}_I32"]) for n in (1, 2))
        self._k_stamp = k["SensorStamp_U64"]
        self._k_status = tuple(tuple(k[f"{f}{n}_{t}"] for f, t in (
            ("StatusWord", "U16"), ("ModesDisplay", "I8"), ("PositionActual", "I32"),
            ("VelocityActual", "I32"), ("FollowingError", "I32"), ("ErrorCode", "U16")))
            for n in (1, 2))
        self._k_echo, self._k_flags = k["SensorStampEcho_U64"], k["DriveFlags_U8"]
        self._idle_cmd = (AxisCommand(), AxisCommand())
        self.stamp = 0
        self._t_step = mono_ns()
        self._t_frame = self._t_step
        self._frames = 0
        self._soc = 0
        self._valid_since_soc = True
        self._t_angles = 0
        self._last_arm = (float("nan"), float("nan"))
        self._enabled = False
        self._resting = True
        self._sto_prev = False
        od.on_write(pd.PARAMS, 1, lambda i, s, val: setattr(
            self.drive, "config", replace(self.drive.config, command_timeout_cycles=int(val))))
        od.on_write(pd.PARAMS, 2, lambda i, s, val: setattr(
            self.wire, "timeout_ns", int(val) * 1_000_000))
        od.on_write(pd.PARAMS, 3, lambda i, s, val: setattr(
            self, "angles_idle_ns", int(val) * 1_000_000))
        self._step(False, None, 1e-3)  # power-up: NOT_READY_TO_SWITCH_ON -> SWITCH_ON_DISABLED

    @classmethod
    def on_bus(cls, ctx: "CnContext") -> "DriveNode":
        """The drive in the cell: the STO wire from the safety relay and the arm angles to the
        plant, on the appliance's zenoh session."""
        angles = bus.RecordPublisher(ctx.session, bus.Key.ANGLES, "<qdd")
        wire = StoWire()
        sub = bus.subscribe(ctx.session, bus.Key.STO_WIRE, wire.on_sample)
        node = cls(ctx.device, wire=wire,
                   publish_angles=lambda t, m1, m2, stamp: angles.put(t, m1, m2,
                                                                      t_data_ns=stamp))
        node._closing = (sub.undeclare, angles.close)
        return node

    def close(self) -> None:
        for fn in self._closing:
            fn()

    # -- the cycle --------------------------------------------------------------------------
    def on_rpdo(self) -> None:
        """This cycle's valid RPDO is in the OD: one drive step with its commands."""
        v = self.v
        (c1, m1, t1), (c2, m2, t2) = self._k_cmd
        cmds = (AxisCommand(v[c1], v[m1], v[t1] / UNITS_PER_RAD),
                AxisCommand(v[c2], v[m2], v[t2] / UNITS_PER_RAD))
        self.stamp = v[self._k_stamp]
        self._valid_since_soc = True
        self.stats.valid_steps += 1
        self._step(True, cmds)

    def app_hooks(self) -> CnAppHooks:
        """What this application gives its device: a drive step on each valid RPDO, the
        missed-cycle rules between frames."""
        return CnAppHooks(on_rpdo_data=self.on_rpdo, step=self._idle_step)

    def _idle_step(self) -> bool:
        self.idle()
        return False  # the TPDO is packed after each PReq anyway

    def idle(self, cn: object = None) -> None:
        """After every poll of the CN: missed cycles (SoC rule, then the timer)."""
        c = self.cn.counters  # type: ignore[attr-defined]
        now = mono_ns()
        frames = c.soc_received + c.preq_received
        if frames != self._frames:
            self._frames, self._t_frame = frames, now
        if c.soc_received != self._soc:
            self._soc = c.soc_received
            if not self._valid_since_soc:
                self.stats.soc_missed_steps += 1
                self._step(False, None)
            self._valid_since_soc = False
            return
        cyc = self.cn.cfg.cycle_us * 1000  # type: ignore[attr-defined]
        if now - self._t_frame > TIMER_SLACK * cyc and now - self._t_step > TIMER_SLACK * cyc:
            n = min(MAX_TIMER_STEPS, int((now - self._t_step) // cyc))
            dt = (now - self._t_step) / n / 1e9
            for _ in range(n):
                self.stats.timer_steps += 1
                self._step(False, None, dt)

    def _step(self, valid: bool, cmds: tuple[AxisCommand, AxisCommand] | None,
              dt: float | None = None) -> None:
        m = mono_ns()
        if dt is None:
            dt = (m - self._t_step) / 1e9
        dt = MIN_DT_S if dt < MIN_DT_S else MAX_DT_S if dt > MAX_DT_S else dt
        self._t_step = m
        if dt * 1e3 > self.stats.max_dt_ms:
            self.stats.max_dt_ms = dt * 1e3
        sto, stale = self.wire.read(m)
        out = self.drive.step(dt, DriveInputs(valid, cmds or self._idle_cmd, sto))
        v = self.v
        moving = False
        enabled = False
        for st, keys in zip(out.axes, self._k_status):
            v[keys[0]] = st.statusword
            v[keys[1]] = st.mode_display
            v[keys[2]] = to_units(st.position)
            v[keys[3]] = to_units(st.velocity)
            v[keys[4]] = to_units(st.following_error)
            v[keys[5]] = st.error_code
            moving = moving or st.velocity != 0.0
            enabled = enabled or st.statusword & 0x6F == 0x27
        timed_out = self.drive.commands_timed_out
        v[self._k_echo] = self.stamp
        v[self._k_flags] = ((pd.FLAG_STO if sto else 0) | (pd.FLAG_STO_WIRE_STALE if stale else 0)
                            | (pd.FLAG_COMMAND_TIMEOUT if timed_out else 0))
        if sto != self._sto_prev or enabled != self._enabled or not self._resting:
            self._record(sto, enabled, moving, timed_out)
        arm = out.arm_rad
        if self._publish is not None and (moving or arm != self._last_arm
                                          or m - self._t_angles >= self.angles_idle_ns):
            self._last_arm, self._t_angles = arm, m
            t = now_ns()
            self._publish(t, arm[0], arm[1], self.stamp or t)
            self.stats.angles_published += 1

    def _record(self, sto: bool, enabled: bool, moving: bool, timed_out: bool) -> None:
        """Times of the stop events, for the E-stop measurement (cold path: edges only)."""
        s = self.stats
        t = now_ns()
        if sto and not self._sto_prev:
            s.sto_ns, s.sto_wire_ns = t, self.wire.last_stamp_ns
        self._sto_prev = sto
        if self._enabled and not enabled:
            s.enable_lost_ns = t
            s.enable_lost_cause = "STO" if sto else "command timeout" if timed_out else "command"
            self._resting = False
        self._enabled = enabled
        if not self._resting and not moving:
            s.stopped_ns, self._resting = t, True

    # -- status -----------------------------------------------------------------------------
    def save_samples(self, path: str) -> None:
        """No per-sample figures to save (CnApplication)."""

    def snapshot(self, final: bool = False) -> dict:  # the last write: the same figures
        d = self.drive
        axes = []
        for a in d.axes:
            axes.append({"state": a.state.name, "homed": a.homed,
                         "position_rad": a.axis.p_act + a.enc_offset,
                         "velocity_rad_s": a.axis.v_act, "error_code": a.error_code})
        return {"stats": asdict(self.stats), "drive": asdict(d.counters), "axes": axes,
                "sto_wire": {"samples": self.wire.samples, "malformed": self.wire.malformed},
                "events": [(e.cycle, e.axis, e.old.name, e.new.name, e.transition, e.cause)
                           for e in list(d.events)[-12:]]}
