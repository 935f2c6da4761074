"""The I/O CN's application: the PLC program, the safety chain and the outputs to the plant.

Three parts with three clocks, as in the cabinet:

* :class:`SafetyChain` is hard-wired, not software on the PLC: E-stops and reset button ->
  safety relay (safety.py) -> STO wire to the drive + the valves' supply. It reacts on zenoh's
  thread the moment a button sample arrives (and on a 10 ms heartbeat thread, which also
  notices a silent plant), never on the node's cycle, so neither a slow PLC scan nor a lost
  PReq delays a stop.
* :class:`OutputStage` is the valve terminal: what the PLC commands, gated by the relay's
  supply contacts (safety.gate_outputs), sent to the plant on change and periodically.
* :class:`IoProgram` is the PLC program on the X20 (paper III-E): it runs the selected ball
  path as a valve sequence (paths.ValveSequencer) on the node itself, every scan. The panel
  only *selects* path and speed by RPDO. Why here: the pulses are 100-1600 ms long and their
  timing is the path; computed on the I/O node they do not depend on the network or on the
  panel (a late or lost PReq, a panel busy with the HMI) and a path survives an MN stall; it is
  also how the real cell is built (the PLC owns its outputs; the HMI writes set-points).

The STO wire is a zenoh key (``bus.Key.STO_WIRE``, its schema in common/bus.py): the relay
state on change and every 10 ms; the drive reads a wire that stays silent (cn_io dead, zenoh cut) as STO active, which is
what a de-energised wire does.
"""
from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

from appliances.common import bus
from appliances.cn_io import process_data as pd
from appliances.cn_io.io_image import LIGHT_BIT, RESET_BIT, pack_inputs, pack_outputs
from appliances.cn_io.paths import ValveSequencer
from appliances.cn_io.process_data import RelayState
from appliances.cn_io.safety import SafetyRelay, gate_outputs
from epl.clock import mono_ns, now_ns
from epl.device import CnAppHooks, CnDevice

if TYPE_CHECKING:
    from appliances.common.cn_appliance import CnContext

log = logging.getLogger("cn_io")

#: heartbeat of the STO wire (bus.Key.STO_WIRE) and of the safety chain's staleness check
STO_WIRE_PERIOD_S = 0.010


@dataclass
class SafetyStats:
    button_samples: int = 0
    buttons_malformed: int = 0
    stale_events: int = 0  # the button samples stopped (E-stop wiring read as open)
    wire_published: int = 0
    last_open_ns: int = 0  # CLOCK_REALTIME when the relay last opened
    last_open_input_ns: int = 0  # stamp of the button sample that opened it
    last_close_ns: int = 0


class SafetyChain:
    """E-stops + reset -> SafetyRelay -> STO wire and valve supply (thread-safe)."""

    def __init__(self, wire: Callable[[int, bool, int, int], None] | None = None,
                 on_change: Callable[[bool], None] | None = None,
                 buttons_timeout_s: float = 0.5) -> None:
        self.relay = SafetyRelay()
        self.stats = SafetyStats()
        self.buttons_timeout_ns = int(buttons_timeout_s * 1e9)
        self._wire = wire  # fn(t_ns, closed, state, input byte)
        self._on_change = on_change
        self._lock = threading.Lock()
        self._cab = self._rob = True  # no sample yet: read as open contacts (pressed)
        self._reset_button = False
        self._hmi_reset = False
        self._t_buttons = None  # mono ns of the last sample
        self.input_stamp_ns = 0  # the plant's stamp of the last sample
        self.stale = True
        self.closed = False
        self.state = RelayState.STOPPED
        self.input_byte = pack_inputs(True, True, False)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- inputs (any thread) ----------------------------------------------------------------
    def feed_buttons(self, estop_cabinet: bool, estop_robot: bool, reset: bool,
                     t_data_ns: int) -> None:
        """A button sample from the plant (pressed = True)."""
        with self._lock:
            self.stats.button_samples += 1
            self._cab, self._rob, self._reset_button = estop_cabinet, estop_robot, reset
            self._t_buttons = mono_ns()
            self.input_stamp_ns = t_data_ns
            self._evaluate()

    def on_buttons_message(self, msg: bus.Message) -> None:
        """bus.BusSubscriber callback for cell/plant/buttons (zenoh's thread)."""
        rec = msg["buttons"]
        if not len(rec):
            with self._lock:
                self.stats.buttons_malformed += 1
            return
        r = rec[-1]
        self.feed_buttons(bool(r["estop_cabinet"]), bool(r["estop_robot"]), bool(r["reset"]),
                          msg.t_data_ns)

    def set_hmi_reset(self, on: bool) -> None:
        """The panel's reset acknowledgement bit (RPDO); acts like the button, on its edge."""
        if on == self._hmi_reset:
            return
        with self._lock:
            self._hmi_reset = on
            self._evaluate()

    def tick(self) -> None:
        """Heartbeat: notice silent button wiring, send the wire state."""
        with self._lock:
            self._evaluate()
            self._send_wire()

    # -- the relay ------------------------------------------------------------------------
    def _evaluate(self) -> None:
        stale = self._t_buttons is None or mono_ns() - self._t_buttons > self.buttons_timeout_ns
        if stale and not self.stale:
            self.stats.stale_events += 1
            log.warning("no button sample for %.0f ms: E-stop wiring read as open",
                        self.buttons_timeout_ns / 1e6)
        self.stale = stale
        if stale:
            inputs = pack_inputs(True, True, self._hmi_reset)
        else:
            inputs = pack_inputs(self._cab, self._rob, self._reset_button or self._hmi_reset)
        out = self.relay.step(0.0, inputs)
        # the input image shows the contacts, not the OR with the HMI bit
        self.input_byte = (out.input_byte & ~RESET_BIT) | (
            RESET_BIT if self._reset_button and not stale else 0)
        self.state = out.state
        if out.closed != self.closed:
            self.closed = out.closed
            t = now_ns()
            if out.closed:
                self.stats.last_close_ns = t
            else:
                self.stats.last_open_ns, self.stats.last_open_input_ns = t, self.input_stamp_ns
            self._send_wire()  # on change: at once
            if self._on_change is not None:
                self._on_change(out.closed)

    def _send_wire(self) -> None:
        if self._wire is not None:
            self._wire(now_ns(), self.closed, int(self.state), self.input_byte)
            self.stats.wire_published += 1

    # -- heartbeat thread -------------------------------------------------------------------
    def start(self, period_s: float = STO_WIRE_PERIOD_S) -> None:
        def loop() -> None:
            while not self._stop.wait(period_s):
                try:
                    self.tick()
                except Exception:  # a dead heartbeat would read as STO: log, keep beating
                    log.exception("safety heartbeat")
        self._thread = threading.Thread(target=loop, name="cn_io-safety", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)


class OutputStage:
    """The valve terminal: commanded word gated by the relay's supply, to the plant."""

    def __init__(self, publish: Callable[[int, int, bool], None] | None = None,
                 refresh_s: float = 0.1) -> None:
        self._publish = publish  # fn(t_ns, valves, light)
        self.refresh_ns = int(refresh_s * 1e9)
        self._lock = threading.Lock()
        self.commanded = 0
        self.supply = False
        self.actual = 0
        self.published = 0
        self._t_pub = 0

    def command(self, word: int) -> None:
        if word == self.commanded:
            return
        with self._lock:
            self.commanded = word
            self._apply(False)

    def set_supply(self, closed: bool) -> None:
        with self._lock:
            self.supply = closed
            self._apply(False)

    def refresh(self) -> None:
        """Re-send the outputs if nothing went out for refresh_s (a restarted plant learns
        them)."""
        if mono_ns() - self._t_pub >= self.refresh_ns:
            with self._lock:
                self._apply(True)

    def _apply(self, force: bool) -> None:
        a = gate_outputs(self.commanded, self.supply)
        if a != self.actual or force:
            self.actual = a
            if self._publish is not None:
                self._publish(now_ns(), a & 0xFF, bool(a & LIGHT_BIT))
                self.published += 1
            self._t_pub = mono_ns()


@dataclass
class ProgramStats:
    valid_rpdo: int = 0
    bad_commands: int = 0  # RPDOs with a path/speed/reserved bit out of range (ignored)
    path_starts: int = 0
    comm_timeouts: int = 0
    scans: int = 0


class IoProgram:
    """The PLC program: RPDO -> path sequencer + manual outputs -> OutputStage; TPDO image."""

    def __init__(self, od: object, chain: SafetyChain, outputs: OutputStage,
                 comm_timeout_s: float = 0.1) -> None:
        self.od, self.chain, self.outputs = od, chain, outputs
        self.v = od.values  # type: ignore[attr-defined]  # process image (cyclic path)
        self.k = pd.LAYOUT.keys()
        self.stats = ProgramStats()
        self.comm_timeout_ns = int(comm_timeout_s * 1e9)
        self.path = 0
        self.speed = 1
        self.seq: ValveSequencer | None = None
        self._t_start: int | None = None
        self._t_valid: int | None = None
        self.comm_ok = False
        self.manual = 0
        self.light = False
        self.bad = False
        self._tpdo_keys = tuple(self.k[n] for n in (
            "ReadInput8Bit1_U8", "InputStamp_U64", "OutputsActual1_U8", "OutputsActual2_U8",
            "PathActive_U8", "PathSpeedActive_U8", "RelayState_U8", "SafetyTrips_U16",
            "IoFlags_U8"))
        self._scan(mono_ns())

    def on_rpdo(self) -> None:
        """A valid PReq's RPDO is in the OD (CnDevice.on_rpdo_data)."""
        v, k = self.v, self.k
        now = mono_ns()
        self.stats.valid_rpdo += 1
        self._t_valid = now
        self.comm_ok = True
        out2, path, speed = v[k["WriteOutput8Bit2_U8"]], v[k["PathSelect_U8"]], v[k["PathSpeed_U8"]]
        hmi = v[k["HmiControl_U8"]]
        self.bad = bool(out2 & 0xFE or hmi & ~pd.HMI_RESET_BIT or path > 3 or speed > 2)
        if self.bad:
            self.stats.bad_commands += 1
        self.manual = v[k["WriteOutput8Bit1_U8"]]
        self.light = bool(out2 & 1)
        if path <= 3 and speed <= 2 and (path, speed) != (self.path, self.speed):
            self._select(path, speed, now)
        self.chain.set_hmi_reset(bool(hmi & pd.HMI_RESET_BIT))
        self._scan(now)

    def _select(self, path: int, speed: int, now: int) -> None:
        self.path, self.speed = path, speed
        self._t_start = None  # starts at the next scan with the valves supplied
        self.seq = ValveSequencer(pd.PATH_NAMES[path], pd.SPEED_NAMES[speed]) if path else None
        if path:
            log.info("path %s at %s speed", pd.PATH_NAMES[path], pd.SPEED_NAMES[speed])

    def idle(self) -> None:
        """One PLC scan outside the RPDO (the sequence keeps its timing between PReqs)."""
        now = mono_ns()
        if self.comm_ok and (self._t_valid is None or now - self._t_valid > self.comm_timeout_ns):
            self.comm_ok = False
            self.stats.comm_timeouts += 1
            self.path = 0  # path stopped; a valid PReq selects it again (restarts it)
            self.seq = None
            log.warning("no valid PReq for %.0f ms: outputs to their safe state",
                        self.comm_timeout_ns / 1e6)
        self._scan(now)
        self.outputs.refresh()

    def _scan(self, now: int) -> None:
        self.stats.scans += 1
        if self.comm_ok:
            valves = self.manual
            if self.seq is not None:
                # the sequence's clock runs while its valves have supply (relay closed): a
                # path selected before the operator's reset, or cut by an E-stop, starts
                # from its first step (its prelude) when the supply returns, as a PLC step
                # chain does after an emergency stop, instead of resuming mid-path with the
                # ball wherever the stop left it
                if not self.chain.closed:
                    self._t_start = None
                elif self._t_start is None:
                    self._t_start = now
                    self.stats.path_starts += 1
                else:
                    valves |= self.seq.step((now - self._t_start) * 1e-9)
            word = pack_outputs(valves, self.light)
        else:
            word = pack_outputs(0, self.light)  # CiA 401 error mode: valves off, light kept
        self.outputs.command(word)
        ch, a = self.chain, self.outputs.actual
        flags = ((0 if self.comm_ok else pd.FLAG_COMM_TIMEOUT)
                 | (pd.FLAG_BUTTONS_STALE if ch.stale else 0)
                 | (pd.FLAG_BAD_COMMAND if self.bad else 0))
        v, tk = self.v, self._tpdo_keys
        v[tk[0]] = ch.input_byte
        v[tk[1]] = ch.input_stamp_ns & 0xFFFF_FFFF_FFFF_FFFF
        v[tk[2]] = a & 0xFF
        v[tk[3]] = 1 if a & LIGHT_BIT else 0
        v[tk[4]] = self.path
        v[tk[5]] = self.speed
        v[tk[6]] = int(ch.state)
        v[tk[7]] = ch.relay.counters.trips & 0xFFFF
        v[tk[8]] = flags


class IoNode:
    """Everything of the I/O CN, wired: chain -> outputs, program on the CN's device; the
    I/O CN's application (appliances.common.cn_appliance.CnApplication).

    `wire` and `publish_outputs` are the zenoh ends (:meth:`on_bus`; None or a list in memory
    tests); the parameters 0x2010 follow SDO writes.
    """

    def __init__(self, device: CnDevice, *,
                 wire: Callable[[int, bool, int, int], None] | None = None,
                 publish_outputs: Callable[[int, int, bool], None] | None = None) -> None:
        od = device.od
        self._closing: tuple[Callable[[], None], ...] = ()
        get = lambda name: od.get(f"IO_Parameters_REC.{name}")  # noqa: E731
        self.outputs = OutputStage(publish_outputs, get("OutputsRefreshMs_U16") / 1e3)
        self.chain = SafetyChain(wire, self.outputs.set_supply, get("ButtonsTimeoutMs_U16") / 1e3)
        self.program = IoProgram(od, self.chain, self.outputs, get("CommTimeoutMs_U16") / 1e3)
        hooks = {1: lambda v: setattr(self.program, "comm_timeout_ns", int(v) * 1_000_000),
                 2: lambda v: setattr(self.chain, "buttons_timeout_ns", int(v) * 1_000_000),
                 3: lambda v: setattr(self.outputs, "refresh_ns", int(v) * 1_000_000)}
        for sub, fn in hooks.items():
            od.on_write(pd.PARAMS, sub, lambda i, s, v, fn=fn: fn(v))

    @classmethod
    def on_bus(cls, ctx: "CnContext") -> "IoNode":
        """The I/O node in the cell: the STO wire to the drive and the outputs to the plant
        published, the plant's buttons subscribed, the safety chain's heartbeat started."""
        wire = bus.RecordPublisher(ctx.session, bus.Key.STO_WIRE, "<qBBB", express=True)
        outs = bus.RecordPublisher(ctx.session, bus.Key.OUTPUTS, "<qBB", express=True)
        node = cls(ctx.device,
                   wire=lambda t, closed, state, inputs: wire.put(t, closed, state, inputs,
                                                                t_data_ns=t),
                   publish_outputs=lambda t, valves, light: outs.put(t, valves, light,
                                                                    t_data_ns=t))
        sub = bus.BusSubscriber(ctx.session, bus.Key.BUTTONS, node.chain.on_buttons_message)
        node.chain.start()
        node._closing = (node.chain.stop, sub.close, wire.close, outs.close)
        return node

    def close(self) -> None:
        for fn in self._closing:
            fn()

    def idle(self, cn: object = None) -> None:
        self.program.idle()

    def app_hooks(self) -> CnAppHooks:
        """What this application gives its device: the PLC program on each valid RPDO, its
        idle work between frames."""
        return CnAppHooks(on_rpdo_data=self.program.on_rpdo, step=self._step)

    def _step(self) -> bool:
        self.program.idle()
        return False  # the TPDO is packed after each PReq anyway

    def save_samples(self, path: str) -> None:
        """No per-sample figures to save (CnApplication)."""

    def snapshot(self, final: bool = False) -> dict:  # the last write: the same figures
        r = self.chain.relay
        return {"program": asdict(self.program.stats), "safety": asdict(self.chain.stats),
                "relay": {"state": self.chain.state.name, "closed": self.chain.closed,
                          "stale": self.chain.stale, **asdict(r.counters),
                          "events": [(e.cycle, e.old.name, e.new.name, e.cause)
                                     for e in list(r.events)[-8:]]},
                "outputs": {"commanded": self.outputs.commanded, "actual": self.outputs.actual,
                            "published": self.outputs.published},
                "path": self.program.path, "speed": self.program.speed}
