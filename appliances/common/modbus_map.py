"""The Modbus/TCP register map between the vision PC (client) and the panel (server), declared once.

Paper III-C: the industrial PC is the Modbus master and the panel the slave; the PC writes the
ball position, the HMI sets the blob detector's parameters, which the PC reads back. Both sides
derive everything from the fields below: the client's packing, the server's datastore and its
validation (exception 02 / 03), and the table in docs/bench_vision.md (`markdown_table()`).

Conventions (fixed here, documented in the table):
- Only holding registers (4x). Reads: FC 03; writes: FC 06, FC 16, FC 23 (read/write multiple,
  which the vision PC uses to write its result and read the parameters in one round trip).
- Addresses are PDU addresses from 0 (mbpoll's references are these + 1).
- 32/64-bit values are big-endian over consecutive registers, high word first (mbpoll -B).
- Values are raw integers; engineering value = raw × scale (ball X/Y: 0.01 mm in an INT32, so
  ±21 km of range and no precision worry; frame time: CLOCK_REALTIME ns in a UINT64).
- A write must cover whole fields of writable registers, else 02 (a torn 32-bit value would be
  a wrong position); a value outside its field's range, or parameters that break a rule below,
  give 03 and change nothing. Addresses outside the map give 02.
"""
from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import Enum, IntEnum

import numpy as np

from appliances.common.geometry import (BALL_RADIUS_MM, FRAME_CAMERA, TABLE_X_MM, TABLE_Y_MM,
                                        PinholeCamera)

UNIT_ID = 1
#: the panel's Modbus/TCP port in UDP (loopback) mode; 502 needs root and may be taken
DEFAULT_PORT = 5020


class RegType(Enum):
    """Register data types: struct code (big-endian), registers used, raw range."""

    UINT16 = ("H", 1, 0, 0xFFFF)
    INT32 = ("i", 2, -(1 << 31), (1 << 31) - 1)
    UINT32 = ("I", 2, 0, (1 << 32) - 1)
    UINT64 = ("Q", 4, 0, (1 << 64) - 1)

    @property
    def code(self) -> str:
        return self.value[0]

    @property
    def words(self) -> int:
        return self.value[1]


class Access(Enum):
    """Who writes a register (everyone may read every register of the map)."""

    VISION = "vision PC writes"  # the result of each frame
    PARAM = "HMI / any client writes"  # the detector's parameters
    PANEL = "read-only"  # maintained by the server


class BlobStatus(IntEnum):
    """Outcome of one frame (result register `status`)."""

    NONE = 0  # nothing written yet (power-up value, never written by the client)
    OK = 1  # exactly one blob in the area range: X/Y are the ball
    NO_BLOB = 2  # no blob in the area range: X/Y mean nothing
    SEVERAL_BLOBS = 3  # more than one: X/Y are the largest, the panel does not use them


@dataclass(frozen=True, slots=True)
class Field:
    name: str
    address: int
    type: RegType
    access: Access
    scale: float = 1.0  # engineering value = raw * scale
    unit: str = ""
    lo: int | None = None  # raw range accepted on write (None: the type's range)
    hi: int | None = None
    doc: str = ""

    @property
    def words(self) -> int:
        return self.type.words

    @property
    def end(self) -> int:
        """One past the last register."""
        return self.address + self.type.words

    @property
    def raw_range(self) -> tuple[int, int]:
        return (self.type.value[2] if self.lo is None else self.lo,
                self.type.value[3] if self.hi is None else self.hi)


@dataclass(frozen=True)
class Block:
    """Consecutive fields read or written together; packs/unpacks with one precompiled struct."""

    name: str
    fields: tuple[Field, ...]

    def __post_init__(self) -> None:
        for a, b in zip(self.fields, self.fields[1:]):
            if a.end != b.address:
                raise ValueError(f"block {self.name}: {b.name} does not follow {a.name}")
        object.__setattr__(self, "_value_struct", struct.Struct(">" + "".join(f.type.code for f in self.fields)))
        object.__setattr__(self, "_reg_struct", struct.Struct(f">{self.count}H"))

    @property
    def address(self) -> int:
        return self.fields[0].address

    @property
    def count(self) -> int:
        return self.fields[-1].end - self.address

    @property
    def end(self) -> int:
        return self.address + self.count

    def pack_raw(self, raw: Mapping[str, int]) -> list[int]:
        """Raw field values -> registers (missing fields: 0)."""
        b = self._value_struct.pack(*(int(raw.get(f.name, 0)) for f in self.fields))
        return list(self._reg_struct.unpack(b))

    def unpack_raw(self, regs) -> dict[str, int]:
        vals = self._value_struct.unpack(self._reg_struct.pack(*regs))
        return {f.name: v for f, v in zip(self.fields, vals)}

    def to_raw(self, values: Mapping[str, float]) -> dict[str, int]:
        """Engineering values -> raw integers (rounded to the field's scale)."""
        return {f.name: int(round(values[f.name] / f.scale)) if f.scale != 1.0 else int(values[f.name])
                for f in self.fields if f.name in values}

    def from_raw(self, raw: Mapping[str, int]) -> dict[str, float | int]:
        return {f.name: (raw[f.name] * f.scale if f.scale != 1.0 else raw[f.name]) for f in self.fields}

    def check(self, raw: Mapping[str, int]) -> str | None:
        """Why these raw values are not acceptable, or None."""
        for f in self.fields:
            lo, hi = f.raw_range
            if f.name in raw and not lo <= raw[f.name] <= hi:
                return f"{f.name}={raw[f.name]} outside {lo}..{hi}"
        return None


_W, _H = FRAME_CAMERA.width, FRAME_CAMERA.height
_V, _P, _R = Access.VISION, Access.PARAM, Access.PANEL

#: written by the vision PC once per frame (one FC 23 / FC 16 of the whole block)
RESULT = Block("result", (
    Field("ball_x", 0, RegType.INT32, _V, 0.01, "mm", -10000, 50000,
          "ball centre X, table frame (geometry.py)"),
    Field("ball_y", 2, RegType.INT32, _V, 0.01, "mm", -10000, 40000, "ball centre Y, table frame"),
    Field("frame_counter", 4, RegType.UINT32, _V, doc="frame index from the camera (+1 per frame)"),
    Field("frame_ts", 6, RegType.UINT64, _V, unit="ns",
          doc="exposure start of the frame, CLOCK_REALTIME (as t_data_ns on zenoh)"),
    Field("status", 10, RegType.UINT16, _V, lo=BlobStatus.OK, hi=BlobStatus.SEVERAL_BLOBS,
          doc="1 ok, 2 no blob, 3 several blobs (0: never written)"),
    Field("blob_count", 11, RegType.UINT16, _V, doc="blobs inside the area range"),
    Field("blob_area", 12, RegType.UINT16, _V, unit="px", doc="area of the reported blob (clipped 65535)"),
    Field("pipeline_us", 13, RegType.UINT16, _V, unit="µs", doc="pipeline time for this frame (clipped)"),
))

#: the detector's parameters, set on the HMI (or by any client), read by the vision PC per frame
PARAMS = Block("params", (
    Field("roi_x", 100, RegType.UINT16, _P, unit="px", lo=0, hi=_W - 1, doc="region of interest, left column"),
    Field("roi_y", 101, RegType.UINT16, _P, unit="px", lo=0, hi=_H - 1, doc="top row"),
    Field("roi_w", 102, RegType.UINT16, _P, unit="px", lo=1, hi=_W, doc="width (roi_x + roi_w <= image width)"),
    Field("roi_h", 103, RegType.UINT16, _P, unit="px", lo=1, hi=_H, doc="height (roi_y + roi_h <= image height)"),
    Field("thresh_low", 104, RegType.UINT16, _P, unit="DN", lo=0, hi=255, doc="threshold band, low end (incl.)"),
    Field("thresh_high", 105, RegType.UINT16, _P, unit="DN", lo=0, hi=255, doc="high end (incl.), >= low"),
    Field("erode_iterations", 106, RegType.UINT16, _P, lo=0, hi=10, doc="3x3 erosions before the band"),
    Field("area_min", 107, RegType.UINT16, _P, unit="px", lo=1, hi=0xFFFF,
          doc="blob area range (after erosion), min"),
    Field("area_max", 108, RegType.UINT16, _P, unit="px", lo=1, hi=0xFFFF, doc="max, >= min"),
    Field("param_revision", 109, RegType.UINT16, _R, doc="+1 (mod 65536) on every accepted parameter change"),
))

#: what the panel makes of the frame source (computed when read)
PANEL = Block("panel", (
    Field("source_stale", 200, RegType.UINT16, _R, doc="1: no result for longer than the stale time"),
    Field("updates", 201, RegType.UINT32, _R, doc="results accepted since start"),
    Field("clients", 203, RegType.UINT16, _R, doc="Modbus/TCP connections open now"),
    Field("age_ms", 204, RegType.UINT16, _R, unit="ms", doc="since the last result (clipped 65535)"),
))

BLOCKS: tuple[Block, ...] = (RESULT, PARAMS, PANEL)
FIELDS: dict[str, Field] = {f.name: f for b in BLOCKS for f in b.fields}
#: registers 0 .. MAP_END-1 span the map (with holes); beyond: 02
MAP_END = max(b.end for b in BLOCKS)


@dataclass(frozen=True, slots=True)
class Rule:
    """A cross-field condition on the parameters (checked on the block after a write)."""

    text: str
    ok: Callable[[Mapping[str, int]], bool]


PARAM_RULES: tuple[Rule, ...] = (
    Rule("thresh_low <= thresh_high", lambda p: p["thresh_low"] <= p["thresh_high"]),
    Rule("area_min <= area_max", lambda p: p["area_min"] <= p["area_max"]),
    Rule(f"roi_x + roi_w <= {_W}", lambda p: p["roi_x"] + p["roi_w"] <= _W),
    Rule(f"roi_y + roi_h <= {_H}", lambda p: p["roi_y"] + p["roi_h"] <= _H),
)


def check_params(raw: Mapping[str, int]) -> str | None:
    """Why this parameter set is not acceptable (range or rule), or None."""
    why = PARAMS.check(raw)
    if why:
        return why
    for r in PARAM_RULES:
        if not r.ok(raw):
            return f"violates {r.text}"
    return None


PARAM_NAMES: tuple[str, ...] = tuple(f.name for f in PARAMS.fields if f.access is Access.PARAM)


def default_params(camera: PinholeCamera = FRAME_CAMERA, *, light_on: bool = True) -> dict[str, int]:
    """The parameters' power-up values (the panel's server starts with them, the vision PC's
    pipeline too), from the frame camera's calibration: the ROI is the table inside its walls,
    the area range brackets the ball's eroded disc (and a motion-blur streak). light_on=False
    gives the band a dark table needs (the operator's job on the HMI; here for tests and
    benches)."""
    xs = np.array([0.0, TABLE_X_MM, 0.0, TABLE_X_MM])
    ys = np.array([0.0, 0.0, TABLE_Y_MM, TABLE_Y_MM])
    u, v = camera.table_to_pixel(xs, ys, BALL_RADIUS_MM)  # the walls at ball-centre height
    # inner box of the (slightly rotated) table outline: no wall pixels inside the ROI
    x0 = max(0, math.ceil(max(u[0], u[2])))
    x1 = min(camera.width, math.floor(min(u[1], u[3])) + 1)
    y0 = max(0, math.ceil(max(v[2], v[3])))
    y1 = min(camera.height, math.floor(min(v[0], v[1])) + 1)
    r_px = camera.fx * BALL_RADIUS_MM / (camera.C[2] - BALL_RADIUS_MM)
    erode = 1 if light_on else 2
    disc = math.pi * (r_px - erode) ** 2
    lo, hi = (150, 255) if light_on else (11, 60)
    return dict(zip(PARAM_NAMES, (x0, y0, x1 - x0, y1 - y0, lo, hi, erode, int(0.4 * disc),
                                  int(2.5 * disc))))


def markdown_table() -> str:
    """The register map as the Markdown table of docs/bench_vision.md (and the README)."""
    rows = ["| address (ref) | name | type | scale | unit | access | range (raw) | meaning |",
            "|---|---|---|---|---|---|---|---|"]
    for b in BLOCKS:
        for f in b.fields:
            span = f"{f.address}" if f.words == 1 else f"{f.address}–{f.end - 1}"
            ref = f"{f.address + 1}" if f.words == 1 else f"{f.address + 1}–{f.end}"
            lo, hi = f.raw_range
            rng = "any" if (f.lo is None and f.hi is None) else f"{lo}..{hi}"
            rows.append(f"| {span} ({ref}) | `{f.name}` | {f.type.name} | {f.scale:g} | {f.unit} | "
                        f"{f.access.value} | {rng} | {f.doc} |")
    return "\n".join(rows)
