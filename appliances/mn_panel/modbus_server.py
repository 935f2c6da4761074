"""The panel's Modbus/TCP server for the vision PC (paper III-C: the panel is the slave).

Embeddable in the panel process next to the POWERLINK cycle without disturbing it: the server has
its own thread and its own asyncio loop; the cycle only calls `latest_position()`, which reads one
immutable tuple (no lock, no I/O). The HMI changes parameters with `set_parameters()`.

The datastore is pymodbus 3.16's SimDevice over the register map of
appliances/common/modbus_map.py; holes in the map are invalid addresses, so pymodbus answers
02 (ILLEGAL DATA ADDRESS) for them by itself. Every access also passes `_action`, which enforces
the map: function codes (holding registers only, else 01), writable fields only and whole fields
only (02), ranges and parameter rules (03). The server's own register image is authoritative;
reads copy the requested span into pymodbus' registers, so the panel's live values (stale flag,
age, clients) are computed when read. Requests to a unit other than UNIT_ID get 0x0B (gateway
target failed to respond), as Modbus/TCP gateways answer for a device that is not there.

Addresses: in UDP (loopback) mode 127.0.0.1:5020; in namespaces the panel's own address
(`epltools.netns.node_ipv4(240)` = 192.168.100.240), see `default_host()`.
"""
from __future__ import annotations

import asyncio
import logging
import math
import threading
from dataclasses import dataclass, field
from typing import NamedTuple

from pymodbus.constants import ExcCodes
from pymodbus.pdu import ExceptionResponse, ModbusPDU
from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

from appliances.common import modbus_map as mm
from appliances.common.modbus_map import PANEL, PARAMS, RESULT, Access, BlobStatus
from epl.clock import mono_ns, now_ns
from epl.dll.ring import SampleRing

log = logging.getLogger(__name__)

#: no result for this long: the frame source is stale (about 6 frames at 64 fps)
DEFAULT_STALE_S = 0.1
_READ_FC = frozenset({3, 6, 16, 23})  # 6/16/23 read back after their write
_WRITE_FC = frozenset({6, 16, 23})
_LATENCY_RING = 1 << 14
_SCALE_X = mm.FIELDS["ball_x"].scale
_SCALE_Y = mm.FIELDS["ball_y"].scale


def default_host(netns: bool) -> str:
    """Where the panel listens: loopback in UDP mode, its segment address in namespaces."""
    if netns:
        from epl.constants import NODE_MN
        from epltools.netns import node_ipv4

        return node_ipv4(NODE_MN)
    return "127.0.0.1"


class VisionFix(NamedTuple):
    """The vision PC's last result as the panel sees it. x/y are NaN unless status is OK or
    SEVERAL_BLOBS; the robot uses only status OK."""

    x_mm: float
    y_mm: float
    frame_ts_ns: int  # exposure start, CLOCK_REALTIME
    status: BlobStatus
    received_ns: int  # CLOCK_REALTIME when the server accepted the write


@dataclass
class ServerStats:
    requests: int = 0
    reads: int = 0
    writes: int = 0
    updates: int = 0  # accepted result writes
    param_changes: int = 0
    exceptions: dict[int, int] = field(default_factory=dict)  # Modbus exception code -> count
    clients: int = 0
    max_clients: int = 0
    connects: int = 0
    stale_transitions: int = 0  # fresh -> stale


class VisionModbusServer:
    """Modbus/TCP server of the panel; start() it, then poll latest_position() from the cycle."""

    def __init__(self, host: str = "127.0.0.1", port: int = mm.DEFAULT_PORT, *, unit_id: int = mm.UNIT_ID,
                 stale_after_s: float = DEFAULT_STALE_S, params: dict[str, int] | None = None) -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"port {port} outside 0..65535")
        if not stale_after_s > 0:
            raise ValueError("stale_after_s must be > 0")
        self.host, self._port, self.unit_id = host, port, unit_id
        self.stale_ns = int(stale_after_s * 1e9)
        self.stats = ServerStats()
        self._image = [0] * (mm.MAP_END + 1)
        self._lock = threading.Lock()  # image writes: server thread vs HMI thread
        self._fix: VisionFix | None = None
        self._fix_mono = 0
        self._stale = True
        self._ring_ts = SampleRing(_LATENCY_RING)  # frame_ts of the last results
        self._ring_rx = SampleRing(_LATENCY_RING)  # and when each was accepted
        self.native_thread_id: int | None = None  # for per-thread CPU accounting (psutil)
        self._writable = bytearray(mm.MAP_END + 1)  # 1 where a client may write
        self._starts = bytearray(mm.MAP_END + 1)  # 1 where a field starts
        self._ends = bytearray(mm.MAP_END + 2)  # 1 where a field ends (one past)
        for f in mm.FIELDS.values():
            self._starts[f.address] = 1
            self._ends[f.end] = 1
            if f.access is not Access.PANEL:
                self._writable[f.address:f.end] = b"\x01" * f.words
        self.set_parameters(**(mm.default_params() if params is None else params))
        self.stats.param_changes = 0
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: ModbusTcpServer | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._stopping: asyncio.Event | None = None

    # --- the panel's API (any thread) -----------------------------------------------------------
    def latest_position(self) -> VisionFix | None:
        """The last result, or None when there is none yet or it is older than the stale time
        (then the frame source is marked stale and the panel must not use it for the robot)."""
        fix = self._fix
        if fix is None:
            return None
        if mono_ns() - self._fix_mono > self.stale_ns:
            self._mark_stale()
            return None
        return fix

    @property
    def last_fix(self) -> VisionFix | None:
        """The last result even when stale (for display; the robot uses latest_position())."""
        return self._fix

    @property
    def stale(self) -> bool:
        if self._fix is None or mono_ns() - self._fix_mono > self.stale_ns:
            self._mark_stale()
        return self._stale

    def parameters(self) -> dict[str, int]:
        """The detector parameters as the vision PC will read them."""
        with self._lock:
            raw = PARAMS.unpack_raw(self._image[PARAMS.address:PARAMS.end])
        return {k: raw[k] for k in mm.PARAM_NAMES}

    def set_parameters(self, **changes: int) -> dict[str, int]:
        """The HMI path: change some parameters (validated like a Modbus write: ValueError)."""
        bad = set(changes) - set(mm.PARAM_NAMES)
        if bad:
            raise ValueError(f"unknown parameter(s) {sorted(bad)}; known: {list(mm.PARAM_NAMES)}")
        with self._lock:
            raw = PARAMS.unpack_raw(self._image[PARAMS.address:PARAMS.end])
            raw.update({k: int(v) for k, v in changes.items()})
            why = mm.check_params(raw)
            if why:
                raise ValueError(f"bad vision parameters: {why}")
            raw["param_revision"] = (raw["param_revision"] + 1) & 0xFFFF
            self._image[PARAMS.address:PARAMS.end] = PARAMS.pack_raw(raw)
        self.stats.param_changes += 1
        return {k: raw[k] for k in mm.PARAM_NAMES}

    def update_log(self) -> tuple[list[int], list[int]]:
        """(frame_ts_ns, received_ns) of the last (up to 16384) accepted results, oldest first."""
        return self._ring_ts.newest().tolist(), self._ring_rx.newest().tolist()

    def latencies_ns(self) -> list[int]:
        """received_ns − frame_ts_ns of the last (up to 16384) accepted results."""
        ts, rx = self.update_log()
        return [r - t for t, r in zip(ts, rx)]

    @property
    def port(self) -> int:
        """The bound port (useful with port=0)."""
        return self._port

    # --- life cycle ------------------------------------------------------------------------------
    def start(self, timeout: float = 5.0) -> VisionModbusServer:
        """Listen in a daemon thread with its own loop; returns once listening (or raises)."""
        if self._thread is not None:
            raise RuntimeError("server already started")
        self._thread = threading.Thread(target=self._run, name="modbus-server", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise TimeoutError(f"Modbus server on {self.host}:{self._port} not up in {timeout} s")
        if self._error is not None:
            self._thread.join(1)
            raise OSError(f"Modbus server cannot listen on {self.host}:{self._port}: {self._error}")
        return self

    def stop(self, timeout: float = 5.0) -> None:
        loop, ev = self._loop, self._stopping
        if loop is not None and ev is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(ev.set)
            except RuntimeError:  # loop already closed
                pass
        if self._thread is not None:
            self._thread.join(timeout)

    def __enter__(self) -> VisionModbusServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        self.native_thread_id = threading.get_native_id()
        try:
            asyncio.run(self._main())
        except BaseException as exc:  # noqa: BLE001 - reported to start()
            self._error = exc
            self._ready.set()

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stopping = asyncio.Event()
        device = SimDevice(self.unit_id, simdata=[
            SimData(b.address, count=b.count, values=0, datatype=DataType.REGISTERS) for b in mm.BLOCKS],
            action=self._action)
        # any other unit ID: one block over the whole address space whose action answers 0x0B
        absent = SimDevice(0, simdata=[SimData(0, count=0x10000, values=0, datatype=DataType.REGISTERS)],
                           action=self._absent)
        self._server = ModbusTcpServer([device, absent], address=(self.host, self._port),
                                       trace_connect=self._on_connect, trace_pdu=self._trace_pdu)
        try:
            await self._server.serve_forever(background=True)
            self._port = self._server.transport.sockets[0].getsockname()[1]
        except BaseException as exc:  # noqa: BLE001
            self._error = exc
            self._ready.set()
            await self._server.shutdown()
            return
        log.info("vision Modbus/TCP server on %s:%d unit %d", self.host, self._port, self.unit_id)
        self._ready.set()
        await self._stopping.wait()
        await self._server.shutdown()

    # --- server thread ---------------------------------------------------------------------------
    def _on_connect(self, connected: bool) -> None:
        st = self.stats
        if connected:
            st.clients += 1
            st.connects += 1
            st.max_clients = max(st.max_clients, st.clients)
        else:
            st.clients = max(0, st.clients - 1)

    def _mark_stale(self) -> None:
        if not self._stale:
            self._stale = True
            self.stats.stale_transitions += 1
            log.warning("vision frame source stale: no result for %.0f ms", self.stale_ns / 1e6)

    def _fail(self, code: ExcCodes) -> ExcCodes:
        return code

    def _trace_pdu(self, sending: bool, pdu: ModbusPDU) -> ModbusPDU:
        """Counts every exception the server answers (its own and pymodbus')."""
        if sending and isinstance(pdu, ExceptionResponse):
            ex = self.stats.exceptions
            code = int(pdu.exception_code)
            ex[code] = ex.get(code, 0) + 1
        return pdu

    async def _absent(self, func_code, start_address, address, count, registers, values):
        return self._fail(ExcCodes.GATEWAY_NO_RESPONSE)

    async def _action(self, func_code: int, start_address: int, address: int, count: int,
                      registers: list[int], values: list[int] | None) -> ExcCodes | None:
        """Called by pymodbus for each access the address check let through (see module doc)."""
        self.stats.requests += 1
        end = address + count
        if values is None:
            if func_code not in _READ_FC:
                return self._fail(ExcCodes.ILLEGAL_FUNCTION)
            self.stats.reads += 1
            with self._lock:
                if end > PANEL.address:
                    self._refresh_panel()
                registers[address - start_address:end - start_address] = self._image[address:end]
            return None
        if func_code not in _WRITE_FC:
            return self._fail(ExcCodes.ILLEGAL_FUNCTION)
        if not (self._starts[address] and self._ends[end] and all(self._writable[address:end])):
            return self._fail(ExcCodes.ILLEGAL_ADDRESS)
        self.stats.writes += 1
        with self._lock:
            return self._write(address, end, values)

    def _write(self, address: int, end: int, values: list[int]) -> ExcCodes | None:
        if any(not 0 <= v <= 0xFFFF for v in values):
            return self._fail(ExcCodes.ILLEGAL_VALUE)
        if address < RESULT.end:  # the vision PC's result (the block alone: PARAMS is far off)
            regs = self._image[RESULT.address:RESULT.end]
            regs[address - RESULT.address:end - RESULT.address] = values
            raw = RESULT.unpack_raw(regs)
            if RESULT.check(raw):
                return self._fail(ExcCodes.ILLEGAL_VALUE)
            self._image[RESULT.address:RESULT.end] = regs
            self._publish(raw)
            return None
        regs = self._image[PARAMS.address:PARAMS.end]
        regs[address - PARAMS.address:end - PARAMS.address] = values
        raw = PARAMS.unpack_raw(regs)
        if mm.check_params(raw):
            return self._fail(ExcCodes.ILLEGAL_VALUE)
        raw["param_revision"] = (raw["param_revision"] + 1) & 0xFFFF
        self._image[PARAMS.address:PARAMS.end] = PARAMS.pack_raw(raw)
        self.stats.param_changes += 1
        return None

    def _publish(self, raw: dict[str, int]) -> None:
        recv = now_ns()
        status = BlobStatus(raw["status"])
        if status is BlobStatus.NO_BLOB:
            x = y = math.nan
        else:
            x, y = raw["ball_x"] * _SCALE_X, raw["ball_y"] * _SCALE_Y
        self._fix = VisionFix(x, y, raw["frame_ts"], status, recv)  # one reference: atomic
        self._fix_mono = mono_ns()
        self._stale = False
        self._ring_ts.append(min(raw["frame_ts"], (1 << 63) - 1))
        self._ring_rx.append(recv)
        self.stats.updates += 1

    def _refresh_panel(self) -> None:
        age = (mono_ns() - self._fix_mono) // 1_000_000 if self._fix is not None else 0xFFFF
        stale = self._fix is None or age * 1_000_000 > self.stale_ns
        self._image[PANEL.address:PANEL.end] = PANEL.pack_raw({
            "source_stale": int(stale), "updates": self.stats.updates & 0xFFFFFFFF,
            "clients": min(self.stats.clients, 0xFFFF), "age_ms": min(age, 0xFFFF)})
