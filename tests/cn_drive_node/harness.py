"""A stand-in for the panel's process-data logic, and the MN dictionary mirroring the drive and
the I/O (MN_BASE 0x2200 / 0x2300), shared by the unit tests, the integration test and the E-stop
bench. The real panel is another appliance; this does only what the tests need: the CiA 402
enable sequence, homing (method 37), a target motion, and the I/O program's set-points.
"""
from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from appliances.cn_drive import process_data as dpd
from appliances.common.cia402 import State
from appliances.cn_drive.process_data import UNITS_PER_RAD
from appliances.cn_io import process_data as ipd
from epl.clock import now_ns
from epl.od import ObjectDictionary
from epl.profiles import node_profile

SW_STATE = {0x40: State.SWITCH_ON_DISABLED, 0x21: State.READY_TO_SWITCH_ON,
            0x23: State.SWITCHED_ON, 0x27: State.OPERATION_ENABLED,
            0x07: State.QUICK_STOP_ACTIVE, 0x0F: State.FAULT_REACTION_ACTIVE, 0x08: State.FAULT}


def sw_state(sw: int) -> State | None:
    s = SW_STATE.get(sw & 0x6F)
    if s is None:
        s = SW_STATE.get(sw & 0x4F)
    return s


def mn_dictionary(drive: bool = True, io: bool = True) -> ObjectDictionary:
    """The MN's dictionary with the mirrors; channel 0 = drive (CN 2), 1 = I/O (CN 3)."""
    layouts = ([(dpd.LAYOUT, dpd.MN_BASE)] if drive else []) + \
        ([(ipd.LAYOUT, ipd.MN_BASE)] if io else [])
    entries = [e for lay, base in layouts for e in lay.mn_entries(base)]
    od = node_profile("mn").extended(entries).object_dictionary()
    # MnDevice looks at channels 0..len(cns)-1 only: put our CNs there
    for ch in range(3):
        od.set(0x1400 + ch, 1, 0)
        od.set(0x1800 + ch, 1, 0)
    for ch, (lay, base) in enumerate(layouts):
        od.set(0x1400 + ch, 1, lay.node_id)
        od.set(0x1800 + ch, 1, lay.node_id)
        lay.configure_mn(od, ch, base)
    return od


@dataclass(frozen=True, slots=True)
class Sample:
    """One cycle as the MN saw it (CLOCK_REALTIME t_ns)."""

    t_ns: int
    sw: tuple[int, int]
    pos: tuple[int, int]
    vel: tuple[int, int]
    ferr: tuple[int, int]
    flags: int
    echo: int
    io_in: int
    io_out: int
    relay: int
    io_flags: int
    path: int


class Panel:
    """Per-cycle logic of a panel (MnDevice.on_process_data)."""

    def __init__(self, od: ObjectDictionary, *, drive: bool = True, io: bool = True,
                 keep: int = 200_000) -> None:
        self.v = od.values
        self.has_drive, self.has_io = drive, io
        self.d = dpd.DriveMirror(od) if drive else None
        self.io = ipd.LAYOUT.keys(ipd.MN_BASE) if io else {}
        self.enable = True
        self.do_homing = True
        #: t (s since the motion started) -> target offset per axis, rad (None: hold)
        self.motion: Callable[[float], tuple[float, float]] | None = None
        self.samples: deque[Sample] = deque(maxlen=keep)
        self.homed = [False, False]
        self.base = [0, 0]  # units: position where the motion starts
        self._home_wait = [0, 0]
        self._fault_cw = [0, 0]
        self._t_motion: int | None = None
        self.path = 0
        self.speed = 1
        self.light = True
        self.manual = 0
        self._reset_cycles = 0
        self.lock = threading.Lock()

    def pulse_reset(self, cycles: int = 20) -> None:
        """HmiControl_U8 bit 0 high for `cycles` cycles (the relay acts on the rising edge)."""
        self._reset_cycles = cycles

    @property
    def reset_pending(self) -> bool:
        return self._reset_cycles > -2  # high, or low for less than two cycles

    def on_cycle(self) -> None:
        t = now_ns()
        v = self.v
        if self.d is not None:
            self._drive(t)
        if self.has_io:
            k = self.io
            v[k["WriteOutput8Bit1_U8"]] = self.manual
            v[k["WriteOutput8Bit2_U8"]] = 1 if self.light else 0
            v[k["PathSelect_U8"]] = self.path
            v[k["PathSpeed_U8"]] = self.speed
            v[k["HmiControl_U8"]] = ipd.HMI_RESET_BIT if self._reset_cycles > 0 else 0
            self._reset_cycles -= 1
        d = self.d
        io = self.io
        self.samples.append(Sample(
            t, (d.statusword(0), d.statusword(1)) if d else (0, 0),
            (d.position(0), d.position(1)) if d else (0, 0),
            (d.velocity(0), d.velocity(1)) if d else (0, 0),
            (d.following_error(0), d.following_error(1)) if d else (0, 0),
            d.flags if d else 0, d.stamp_echo if d else 0,
            v[io["ReadInput8Bit1_U8"]] if io else 0, v[io["OutputsActual1_U8"]] if io else 0,
            v[io["RelayState_U8"]] if io else 0, v[io["IoFlags_U8"]] if io else 0,
            v[io["PathActive_U8"]] if io else 0))

    def _drive(self, t: int) -> None:
        d = self.d
        d.set_stamp(t)
        for ax in (0, 1):
            sw = d.statusword(ax)
            st = sw_state(sw)
            pos = d.position(ax)
            mode = 6 if self.do_homing and not self.homed[ax] else 1
            if st is State.FAULT:
                self._fault_cw[ax] ^= 0x80  # fault reset on a rising edge of bit 7
                d.command(ax, self._fault_cw[ax], pos, mode)
                continue
            if not self.enable:
                d.command(ax, 0x06, pos, mode)
                continue
            cw = {State.SWITCH_ON_DISABLED: 0x06, State.READY_TO_SWITCH_ON: 0x07}.get(st, 0x0F)
            target = pos
            if st is State.OPERATION_ENABLED:
                if mode == 6:
                    if sw & 0x1000 and self._home_wait[ax] > 0:
                        self.homed[ax] = True  # homing attained (bit 12): profile position next
                        mode = 1
                    else:
                        self._home_wait[ax] += 1
                        if self._home_wait[ax] % 10 > 1:  # rising edge of bit 4, retried
                            cw |= 0x10
                elif self.motion is not None and self._t_motion is not None:
                    off = self.motion((t - self._t_motion) * 1e-9)[ax]
                    target = self.base[ax] + round(off * UNITS_PER_RAD)
            else:
                self._home_wait[ax] = 0
            d.command(ax, cw, target, mode)
        in_oe = self._in_oe()
        if self._t_motion is not None and not in_oe:
            self._t_motion = None  # enable lost: the motion starts again from where it is
        if self._t_motion is None and in_oe and (all(self.homed) or not self.do_homing):
            self._t_motion = t
            self.base = [d.position(0), d.position(1)]

    def _in_oe(self) -> bool:
        d = self.d
        return all(sw_state(d.statusword(ax)) is State.OPERATION_ENABLED for ax in (0, 1))

    def states(self) -> tuple[State | None, State | None]:
        d = self.d
        return sw_state(d.statusword(0)), sw_state(d.statusword(1))


def sine(amplitude_rad: float = 0.2, freq_hz: float = 0.5) -> Callable[[float], tuple[float, float]]:
    def f(t: float) -> tuple[float, float]:
        s = amplitude_rad * math.sin(2 * math.pi * freq_hz * t)
        return s, -s
    return f
