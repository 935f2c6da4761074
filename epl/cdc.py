"""The concise device configuration (CDC): the MN's configuration file, as openPOWERLINK's MN
loads it (``mnobd.cdc``) and openCONFIGURATOR writes it.

Format (little-endian, as openPOWERLINK's loader reads it): a UNSIGNED32 count of entries, then
each entry as Index (UNSIGNED16), SubIndex (UNSIGNED8), Size (UNSIGNED32) and Size octets of
data, the object's wire encoding. The MN writes every entry into its own dictionary in order;
entry 0x1F22/N (CFM_ConciseDcfList_ADOM) is a DOMAIN holding CN N's own concise DCF in the same
format, which the MN downloads to the CN by SDO when it boots it (0x1F26/0x1F27 N, the expected
VerifyConfigurationDate/Time, let it skip a CN that reports them already). See docs/interop.md.

:func:`cell_cdc` builds the cell's network as one: per CN its PDO mapping, cycle and thresholds,
and on the MN's side the CN list (0x1F81), PRes timeouts and the MN's mapping of each channel
onto the DS 302-4 process image objects (0xA000..0xAFFF: PI_Input_*, PI_Output_*), which an
openPOWERLINK MN has; :func:`apply_to_mn` loads one into an MN's dictionary.
"""
from __future__ import annotations

import logging
import struct
from dataclasses import dataclass, field
from typing import Iterable, Sequence

from epl.od import Access, DataType, ObjectDictionary, array, encode_value
from epl.pdo import MappingEntry, mapping_writes
from epl.sdo.errors import SdoAbortError

log = logging.getLogger("epl.cdc")
T = DataType
_COUNT = struct.Struct("<I")
_HEAD = struct.Struct("<HBI")
#: a CDC entry: (index, sub-index, data as on the wire)
CdcEntry = tuple[int, int, bytes]


class CdcError(ValueError):
    """A file that is not a concise DCF (one line, what and where)."""


def encode(entries: Sequence[CdcEntry]) -> bytes:
    out = bytearray(_COUNT.pack(len(entries)))
    for index, sub, data in entries:
        out += _HEAD.pack(index, sub, len(data)) + data
    return bytes(out)


def decode(raw: bytes) -> list[CdcEntry]:
    if len(raw) < 4:
        raise CdcError(f"{len(raw)} octets: no entry count")
    (n,) = _COUNT.unpack_from(raw)
    pos, out = 4, []
    for i in range(n):
        if pos + _HEAD.size > len(raw):
            raise CdcError(f"entry {i + 1} of {n}: header past the end (offset {pos})")
        index, sub, size = _HEAD.unpack_from(raw, pos)
        pos += _HEAD.size
        if pos + size > len(raw):
            raise CdcError(f"entry {i + 1} of {n} (0x{index:04X}/{sub}): {size} octets past "
                           f"the end")
        out.append((index, sub, bytes(raw[pos:pos + size])))
        pos += size
    if pos != len(raw):
        raise CdcError(f"{len(raw) - pos} octets after the last of {n} entries")
    return out


def text(entries: Sequence[CdcEntry], indent: str = "") -> str:
    """The entries as openCONFIGURATOR's mnobd.txt shows them (hex: index sub size data)."""
    lines = [f"{indent}{len(entries):08X}"]
    for index, sub, data in entries:
        lines.append(f"{indent}{index:04X}\t{sub:02X}\t{len(data):08X}\t{data[::-1].hex().upper()}"
                     if index != 0x1F22 else f"{indent}{index:04X}\t{sub:02X}\t{len(data):08X}")
        if index == 0x1F22 and data:
            lines.append(text(decode(data), indent + "    "))
    return "\n".join(lines)


@dataclass
class Cdc:
    """A CDC split the way an MN uses it: its own entries, and each CN's concise DCF."""

    mn: list[CdcEntry] = field(default_factory=list)
    cns: dict[int, list[CdcEntry]] = field(default_factory=dict)

    @classmethod
    def parse(cls, raw: bytes) -> "Cdc":
        out = cls()
        for index, sub, data in decode(raw):
            if index == 0x1F22:
                try:
                    out.cns[sub] = decode(data)
                except CdcError as exc:
                    raise CdcError(f"0x1F22/{sub} (the DCF of CN {sub}): {exc}") from None
            else:
                out.mn.append((index, sub, data))
        return out

    def nodes(self) -> dict[int, int]:
        """CN node ID -> NMT_NodeAssignment (0x1F81) as the CDC leaves it."""
        out: dict[int, int] = {}
        for index, sub, data in self.mn:
            if index == 0x1F81 and len(data) == 4:
                out[sub] = int.from_bytes(data, "little")
        return {n: a for n, a in out.items() if a & 0x3 == 0x3}  # exists, is a CN

    def value(self, index: int, sub: int) -> bytes | None:
        """The last value the MN's own entries give (index, sub), or None."""
        found = None
        for i, s, d in self.mn:
            if (i, s) == (index, sub):
                found = d
        return found


# -- the MN's process image objects (DS 302-4) -------------------------------------------------
#: type -> (first PI_Input index, indices of that type); PI_Output at +0x480
PI_INPUT: dict[DataType, tuple[int, int]] = {
    T.INTEGER8: (0xA000, 16), T.UNSIGNED8: (0xA040, 16), T.INTEGER16: (0xA0C0, 8),
    T.UNSIGNED16: (0xA100, 8), T.INTEGER32: (0xA1C0, 4), T.UNSIGNED32: (0xA200, 4),
    T.REAL32: (0xA240, 8), T.INTEGER64: (0xA400, 2), T.UNSIGNED64: (0xA440, 2)}
PI_OUTPUT_SHIFT = 0x480
PI_SUBS = 252
_NAMES = {T.INTEGER8: "I8", T.UNSIGNED8: "U8", T.INTEGER16: "I16", T.UNSIGNED16: "U16",
          T.INTEGER32: "I32", T.UNSIGNED32: "U32", T.REAL32: "R32", T.INTEGER64: "I64",
          T.UNSIGNED64: "U64"}


def pi_object(index: int):
    """The DS 302-4 process image ARRAY declared at ``index``, or None outside the image."""
    for dt, (base, count) in PI_INPUT.items():
        for out, shift in ((False, 0), (True, PI_OUTPUT_SHIFT)):
            if base + shift <= index < base + shift + count:
                kind = "Output" if out else "Input"
                return array(index, f"PI_{kind}_{_NAMES[dt]}_{index:04X}h_A{_NAMES[dt]}", dt,
                             PI_SUBS, f"PI_{kind}_{_NAMES[dt]}", Access.RW, pdo=True)
    return None


class _PiAllocator:
    """Hands out process image sub-entries in order, per type and direction."""

    def __init__(self) -> None:
        self.next: dict[tuple[DataType, bool], int] = {}

    def take(self, dt: DataType, output: bool) -> tuple[int, int]:
        if dt not in PI_INPUT:
            raise ValueError(f"no DS 302-4 process image object for {dt.name}")
        base, count = PI_INPUT[dt]
        n = self.next.get((dt, output), 0)
        if n >= count * PI_SUBS:
            raise ValueError(f"process image of {dt.name} full")
        self.next[(dt, output)] = n + 1
        return base + (PI_OUTPUT_SHIFT if output else 0) + n // PI_SUBS, n % PI_SUBS + 1


# -- building the cell's CDC -----------------------------------------------------------------
@dataclass(frozen=True)
class CnConfiguration:
    """What the CDC says of one CN."""

    node_id: int
    #: its PDO mapping writes (0x1600/0x1A00, DS 301 order), as epl.pdo.mapping_writes gives
    mapping: tuple[CdcEntry, ...]
    #: the types of its RPDO (PReq) and TPDO (PRes) objects, in payload order
    rpdo_types: tuple[DataType, ...]
    tpdo_types: tuple[DataType, ...]
    mandatory: bool = True
    identity: tuple[int, int, int, int, int] = (0, 0, 0, 0, 0)  # 0x1F84..0x1F88; 0 unchecked
    loss_threshold: int = 15
    pres_timeout_ns: int = 400_000


def _u(dt: DataType, v: int) -> bytes:
    return encode_value(dt, v)


def cell_cdc(cns: Iterable[CnConfiguration], *, cycle_us: int, conf_date: int, conf_time: int,
             mn_loss_threshold: int = 15, loss_of_frame_tolerance_ns: int = 100_000,
             mn_image: int | None = None,
             identity_objects: tuple[int, ...] = (0x1F84, 0x1F85, 0x1F86, 0x1F87, 0x1F88)
             ) -> bytes:
    """The network as a CDC: the MN's entries (as openCONFIGURATOR orders them) and each CN's
    concise DCF; ``conf_date``/``conf_time`` are written to each CN's 0x1020 and expected in
    0x1F26/0x1F27, so a CN already configured is not configured again. ``mn_image``: the MN's
    process image holds that many octets each way (openPOWERLINK's demo MN: 4), so the MN maps
    only the first octets of the CNs' PDOs, as UNSIGNED8; None: every object, typed.
    ``identity_objects``: which of 0x1F84..0x1F88 the target MN has (openPOWERLINK's demo MN:
    0x1F84 only; its loader stops at an entry its dictionary lacks)."""
    cns = list(cns)
    u8, u16, u32 = T.UNSIGNED8, T.UNSIGNED16, T.UNSIGNED32
    mn: list[CdcEntry] = []
    assign = {c.node_id: 0x7 | (0x8 if c.mandatory else 0) for c in cns}
    mn += [(0x1F81, n, _u(u32, a)) for n, a in assign.items()]
    for ch in range(len(cns)):
        mn += [(0x1600 + ch, 0, _u(u8, 0)), (0x1A00 + ch, 0, _u(u8, 0))]
    mn.append((0x1006, 0, _u(u32, cycle_us)))
    mn.append((0x1C14, 0, _u(u32, loss_of_frame_tolerance_ns)))
    for c in cns:
        mn.append((0x1C09, c.node_id, _u(u32, c.loss_threshold)))
        for k, v in enumerate(c.identity):
            if v and 0x1F84 + k in identity_objects:
                mn.append((0x1F84 + k, c.node_id, _u(u32, v)))
        mn += [(0x1F26, c.node_id, _u(u32, conf_date)), (0x1F27, c.node_id, _u(u32, conf_time)),
               (0x1F92, c.node_id, _u(u32, c.pres_timeout_ns))]
    pi = _PiAllocator()
    counts = []
    left = {False: mn_image, True: mn_image}
    for c in cns:
        for index, size in ((0x1F8B, _size(c.rpdo_types)), (0x1F8D, _size(c.tpdo_types))):
            if size > 36:  # NMT_MNPReqPayloadLimitList_AU16 / NMT_PResPayloadLimitList_AU16
                mn.append((index, c.node_id, _u(u16, size)))
    for ch, c in enumerate(cns):
        mn += [(0x1400 + ch, 1, _u(u8, c.node_id)), (0x1800 + ch, 1, _u(u8, c.node_id))]
        # DS 302-4 names the image from the application's side: what the MN receives (its
        # RPDO, the CN's PRes) is PI_Output (0xA480..), what it sends PI_Input (0xA000..)
        for mapping, types, output in ((0x1600 + ch, c.tpdo_types, True),
                                       (0x1A00 + ch, c.rpdo_types, False)):
            if mn_image is not None:  # the first octets, one UNSIGNED8 each
                n = min(left[output] or 0, _size(types))
                left[output] = (left[output] or 0) - n
                types = (T.UNSIGNED8,) * n
            pos = 0
            for i, dt in enumerate(types, 1):
                index, sub = pi.take(dt, output)
                mn.append((mapping, i, _u(T.UNSIGNED64,
                                          MappingEntry(index, sub, pos, dt.bits).encode())))
                pos += dt.bits
            counts.append((mapping, len(types)))
    mn += [(m, 0, _u(u8, n)) for m, n in counts]
    entries = list(mn)
    for c in cns:
        dcf: list[CdcEntry] = [(0x1600, 0, _u(u8, 0)), (0x1A00, 0, _u(u8, 0)),
                               (0x1006, 0, _u(u32, cycle_us)),
                               (0x1020, 1, _u(u32, conf_date)), (0x1020, 2, _u(u32, conf_time)),
                               (0x1C0B, 3, _u(u32, c.loss_threshold)),
                               (0x1C14, 0, _u(u32, loss_of_frame_tolerance_ns)),
                               (0x1F98, 4, _u(u16, max(36, _size(c.rpdo_types)))),
                               (0x1F98, 5, _u(u16, max(36, _size(c.tpdo_types))))]
        dcf += [w for w in c.mapping if w[1] != 0]  # entries, then both counts
        dcf += [w for w in c.mapping if w[1] == 0 and w[2] != b"\0"]
        entries.append((0x1F22, c.node_id, encode(dcf)))
    entries += [(0x1F81, n, _u(u32, a | 0x8000_0000)) for n, a in assign.items()]
    return encode(entries)


def _size(types: Sequence[DataType]) -> int:
    return sum(t.bits for t in types) // 8


# -- loading one into an MN --------------------------------------------------------------------
#: the MN's PDO channel objects (an application that maps its own channels keeps them)
PDO_OBJECTS = range(0x1400, 0x1C00)


def apply_to_mn(od: ObjectDictionary, cdc: Cdc, *, keep_pdo: bool = False) -> list[str]:
    """Write the CDC into the MN's dictionary: its own entries (DS 302-4 process image objects
    declared where the mapping needs them), then each CN's DCF into 0x1F22/N. ``keep_pdo``:
    the application owns the MN's PDO channels (the panel's mirrors) and keeps them. Returns
    one line per entry the dictionary refused (written on, as openPOWERLINK's loader does)."""
    refused = []
    for index, sub, data in cdc.mn:
        if keep_pdo and index in PDO_OBJECTS:
            continue
        if index not in od:
            e = pi_object(index)
            if e is not None:
                od.add(e)
        if 0x1600 <= index < 0x1C00 and sub > 0 and len(data) == 8:
            target = MappingEntry.decode(int.from_bytes(data, "little")).index
            if target not in od and (e := pi_object(target)) is not None:
                od.add(e)
        try:
            od.write_bytes(index, sub, data, check_access=False)
        except (SdoAbortError, KeyError) as exc:
            refused.append(f"0x{index:04X}/{sub}: {exc}")
    for node, dcf in cdc.cns.items():
        try:
            od.write_bytes(0x1F22, node, encode(dcf), check_access=False)
        except (SdoAbortError, KeyError) as exc:
            refused.append(f"0x1F22/{node}: {exc}")
    for line in refused:
        log.warning("CDC entry not taken: %s", line)
    return refused


def mapping_configuration(node_id: int, od: ObjectDictionary, rpdo: Sequence[tuple[int, int]],
                          tpdo: Sequence[tuple[int, int]], **kw) -> CnConfiguration:
    """A CN's CDC part from its dictionary and the objects its RPDO/TPDO carry."""
    from epl.pdo import mapping_entries

    writes = (mapping_writes(0x1600, mapping_entries(od, rpdo))
              + mapping_writes(0x1A00, mapping_entries(od, tpdo)))
    types = lambda objs: tuple(od.variable(i, s).data_type for i, s in objs)  # noqa: E731
    return CnConfiguration(node_id, tuple(writes), types(rpdo), types(tpdo), **kw)


def load_into_mn(od: ObjectDictionary, path: str, *, keep_pdo: bool = False) -> tuple[int, ...]:
    """Load the CDC file at ``path`` into the MN's dictionary (:func:`apply_to_mn`); returns
    the CNs it assigns (0x1F81), in node ID order. CdcError / OSError: the file is unusable."""
    with open(path, "rb") as f:
        cdc = Cdc.parse(f.read())
    nodes = tuple(sorted(cdc.nodes()))
    if not nodes:
        raise CdcError(f"{path}: assigns no CN (0x1F81)")
    apply_to_mn(od, cdc, keep_pdo=keep_pdo)
    log.info("CDC %s: CNs %s, cycle %d µs", path, ", ".join(map(str, nodes)),
             int(od.get(0x1006)))
    return nodes
