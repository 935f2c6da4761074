"""The latency analysis of a live segment: `eplcell latency --live`.

A packet socket (:class:`LiveTap`) hears every POWERLINK frame on an interface (raw Ethernet,
EtherType 0x88AB, or POWERLINK/UDP, port 3819) with its kernel timestamp, as a capture would;
:class:`LiveWindows` keeps them in memory and, every second, cuts the frames up to the last SoC
(whole cycles only: a PReq's PRes is never split from it) into a window that goes through the
same analysis as a capture file (:func:`epltools.analysis.report.analyse_capture`). So a
window's JSON has the file mode's keys, and its figures are the ones a capture of the same
frames gives.

Watching never touches the cycle: the tap is a socket of its own in this process (the kernel
hands it a clone of each frame), the process lowers its priority, and the analysis runs once a
window on numpy columns.
"""
from __future__ import annotations

import contextlib
import ctypes
import os
import select
import socket
import struct
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from epl.constants import ETHERTYPE_EPL, UDP_PORT_EPL, node_name
from epl.transport.raw import ANC_SIZE, SO_TIMESTAMPNS, kernel_stamp_ns
from epltools.analysis.capture import Capture
from epltools.analysis.report import LatencyReport, analyse_capture

ETH_P_ALL = 0x0003
SO_ATTACH_FILTER = 26
SO_RCVBUFFORCE = 33
PACKET_OUTGOING = 4
LINKTYPE_ETHERNET = 1
_ETH = 14
_UDP_PAYLOAD = _ETH + 20 + 8  # IPv4 without options, UDP
#: classic BPF: EtherType 0x88AB, or an unfragmented IPv4 UDP datagram from or to port 3819
_FILTER = [
    (0x28, 0, 0, 12),                  # 0  ldh [12]          EtherType
    (0x15, 10, 0, ETHERTYPE_EPL),      # 1  == 0x88AB -> 12 accept
    (0x15, 0, 10, 0x0800),             # 2  != IPv4 -> 13 drop
    (0x30, 0, 0, 23),                  # 3  ldb [23]          IP protocol
    (0x15, 0, 8, 17),                  # 4  != UDP -> 13
    (0x28, 0, 0, 20),                  # 5  ldh [20]          flags, fragment offset
    (0x45, 6, 0, 0x1FFF),              # 6  a fragment -> 13
    (0xB1, 0, 0, _ETH),                # 7  ldxb 4*([14]&0xf) IP header length
    (0x48, 0, 0, _ETH),                # 8  ldh [x+14]        source port
    (0x15, 2, 0, UDP_PORT_EPL),        # 9  == 3819 -> 12
    (0x48, 0, 0, _ETH + 2),            # 10 ldh [x+16]        destination port
    (0x15, 0, 1, UDP_PORT_EPL),        # 11 == 3819 -> 12, else 13
    (0x06, 0, 0, 0xFFFF),              # 12 accept
    (0x06, 0, 0, 0),                   # 13 drop
]
MAX_SNAP = 1600


class LiveTap:
    """Every POWERLINK frame an interface sees (``ifname`` None: every interface of the
    namespace), stamped by the kernel. ``ingress_only``: frames as they arrive, not the ones
    this namespace sends (a bridge namespace sees each frame once, as it enters the bridge);
    ``exclude``: interfaces not to count (the bridge itself); on ``lo`` each datagram is heard
    once, not as it leaves and again as it arrives. Needs CAP_NET_RAW."""

    def __init__(self, ifname: str | None = None, *, ingress_only: bool = False,
                 exclude: Iterable[str] = (), rcvbuf: int = 32 << 20) -> None:
        try:
            sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
        except PermissionError:
            raise PermissionError("watching a segment needs CAP_NET_RAW: run as root") from None
        self._sock = sock
        try:
            prog = ctypes.create_string_buffer(b"".join(struct.pack("HBBI", *i) for i in _FILTER))
            sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER,
                            struct.pack("HL", len(_FILTER), ctypes.addressof(prog)))
            if ifname:
                sock.bind((ifname, ETH_P_ALL))
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            sock.setblocking(False)
            # seconds of frames: a window's analysis must not make the kernel drop any; root
            # may go past net.core.rmem_max, others get what it allows
            forced = rcvbuf
            with contextlib.suppress(PermissionError):
                sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, forced)
                forced = 0
            if forced:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, forced)
        except BaseException:
            sock.close()
            raise
        self._flush()  # what arrived before the filter was attached
        self.ingress_only = ingress_only
        self.exclude = frozenset(exclude)
        self._buf = bytearray(MAX_SNAP)
        self._bufs = [memoryview(self._buf)]
        self.frames = 0

    def _flush(self) -> None:
        with contextlib.suppress(BlockingIOError, InterruptedError):
            while True:
                self._sock.recv(MAX_SNAP)

    def fileno(self) -> int:
        return self._sock.fileno()

    def drain(self, into: LiveWindows) -> int:
        """Every frame waiting in the socket, into the windows; how many."""
        n0 = self.frames
        sock, buf, bufs = self._sock, self._buf, self._bufs
        while True:
            try:
                n, anc, _flags, addr = sock.recvmsg_into(bufs, ANC_SIZE)
            except (BlockingIOError, InterruptedError):
                return self.frames - n0
            except OSError:  # the interface went down: nothing to hear until it is back
                return self.frames - n0
            out = addr[2] == PACKET_OUTGOING
            if addr[0] in self.exclude or (out and (self.ingress_only or addr[0] == "lo")):
                continue
            self.frames += 1
            into.add(kernel_stamp_ns(anc), bytes(buf[:n]))

    def close(self) -> None:
        self._sock.close()


def _is_soc(frame: bytes) -> bool:
    if frame[12] == 0x88 and frame[13] == 0xAB:
        return len(frame) > _ETH and frame[_ETH] & 0x7F == 0x01
    return len(frame) > _UDP_PAYLOAD and frame[_UDP_PAYLOAD] & 0x7F == 0x01


@dataclass
class LiveWindows:
    """Frames heard so far, cut into whole-cycle windows."""

    name: str
    cycle_us: float | None = None
    t: list[int] = field(default_factory=list)
    data: list[bytes] = field(default_factory=list)
    _socs: list[int] = field(default_factory=list)  # indexes of SoC frames in t/data

    def add(self, t_ns: int, frame: bytes) -> None:
        if _is_soc(frame):
            self._socs.append(len(self.t))
        self.t.append(t_ns)
        self.data.append(frame)

    def cut(self) -> Window | None:
        """The frames from the first to before the last SoC as one window (None while there
        are fewer than two SoCs); the last SoC and what follows it start the next window."""
        if len(self._socs) < 2:
            return None
        start, end = self._socs[0], self._socs[-1]  # (before the first SoC: a partial cycle)
        bounds = (self.t[start], self.t[end])
        t = np.asarray(self.t[start:end], dtype=np.int64)
        order = np.argsort(t, kind="stable")  # a bridge's ports may hand frames over crossed
        frames = [self.data[start + i] for i in order]
        del self.t[:end], self.data[:end]
        self._socs = [0]
        lengths = np.fromiter((len(f) for f in frames), dtype=np.int64, count=len(frames))
        raw = b"".join(frames)
        off = np.zeros(len(frames), dtype=np.int64)
        np.cumsum(lengths[:-1], out=off[1:])
        cap = Capture(raw, np.frombuffer(raw, dtype=np.uint8), off, lengths, t[order],
                      np.full(len(frames), LINKTYPE_ETHERNET, dtype=np.int32), "live", 0)
        return Window(analyse_capture(cap, self.name, self.cycle_us), *bounds)


@dataclass(frozen=True)
class Window:
    """One window's report; it holds the frames from ``start_ns`` (a SoC) to before
    ``end_ns`` (the SoC that starts the next window)."""

    report: LatencyReport
    start_ns: int
    end_ns: int


def window_json(w: Window) -> dict:
    """One window as the file mode's JSON object, plus where it lies in time."""
    return {**w.report.to_json(), "window": {"start_ns": w.start_ns, "end_ns": w.end_ns}}


def window_line(w: Window, states: dict[int, str]) -> str:
    """One window as one line; ``states`` (each node's last NMT state) is updated and the
    changes since the last window are named."""
    r = w.report
    c = r.cycles
    j = c.jitter
    parts = [time.strftime("%H:%M:%S", time.localtime(r.start_ns / 1e9)),
             f"cycles {c.cycles} ({c.skipped_cycles} skipped)",
             "SoC jitter " + ("-" if j.p50 is None else f"p50 {j.p50:.0f} p99 {j.p99:.0f} µs")]
    changes = []
    for n, nr in r.nodes.items():
        p = nr.pres_latency
        if nr.polls:
            lat = "-" if p.p50 is None else f"{p.p50:.0f}/{p.p99:.0f} µs"
            parts.append(f"{node_name(n)} PRes {lat}, {nr.missed_pres} missed")
        if nr.timeline is not None:
            for x in nr.timeline.transitions:
                if states.get(n) != x.state:
                    if n in states:
                        changes.append(f"{node_name(n)} {states[n]}→{x.state}")
                    states[n] = x.state
    if changes:
        parts.append("NMT " + ", ".join(changes))
    return "  ".join(parts)


def watch(tap: LiveTap, windows: LiveWindows, on_window: Callable[[Window], None],
          *, every_s: float = 1.0, stop: Callable[[], bool] = lambda: False,
          duration_s: float | None = None) -> None:
    """Hear frames; every ``every_s`` hand the last whole cycles to ``on_window``; until
    ``stop()`` or ``duration_s``."""
    with contextlib.suppress(OSError):
        os.nice(10)  # below every node: the watcher takes only CPU nobody else wants
    end = None if duration_s is None else time.monotonic() + duration_s
    nxt = time.monotonic() + every_s
    while not stop() and (end is None or time.monotonic() < end):
        timeout = max(0.0, nxt - time.monotonic())
        with contextlib.suppress(InterruptedError):
            if select.select([tap], [], [], timeout)[0]:
                tap.drain(windows)
        if time.monotonic() >= nxt:
            nxt += every_s
            tap.drain(windows)
            w = windows.cut()
            if w is not None:
                on_window(w)
