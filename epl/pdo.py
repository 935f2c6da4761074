"""PDO mapping and the cyclic copy between the object dictionary and PReq/PRes payloads.

DS 301 §6.4: a PDO channel is a communication record (0x1400+ch RPDO / 0x1800+ch TPDO;
sub 1 NodeID_U8, sub 2 MappingVersion_U8) and a mapping array (0x1600+ch / 0x1A00+ch) whose
UNSIGNED64 entries each place one object in the payload::

    bits 63..48 Length | 47..32 Offset | 31..24 reserved | 23..16 SubIndex | 15..0 Index

Offset and Length are in bits. The mapping is read ONCE into a :class:`CopyPlan` (one
pre-compiled ``struct.Struct`` over the payload and the dictionary keys it fills), so each
cycle only runs one ``pack_into`` / ``unpack_from``; the plan is rebuilt when the mapping is
rewritten (by SDO during configuration: sub 0 := 0, entries, sub 0 := n, as DS 301 asks).
Writing sub 0 validates the new mapping and refuses it with the DS 301 abort code.

This stack maps whole objects on octet boundaries (what every cell device needs); a bit
offset or a partial length is refused with OBJECT_NOT_MAPPABLE.
"""
from __future__ import annotations

import struct
import time
from operator import itemgetter
from dataclasses import dataclass
from typing import Iterable, Sequence

from epl.constants import C_DLL_ISOCHR_MAX_PAYL
from epl.constants import SdoAbortCode as A
from epl.od import STRUCTS, DataType, Key, ObjectDictionary, encode_value
from epl.sdo.errors import SdoAbortError

RPDO_COMM, RPDO_MAPPING = 0x1400, 0x1600
TPDO_COMM, TPDO_MAPPING = 0x1800, 0x1A00


@dataclass(frozen=True)
class MappingEntry:
    """One PDO mapping entry (an UNSIGNED64 of 0x16xx/0x1Axx), offset and length in bits."""

    index: int
    sub: int
    offset: int
    length: int

    def encode(self) -> int:
        if not (0 <= self.length < 1 << 16 and 0 <= self.offset < 1 << 16):
            raise ValueError(f"mapping offset/length out of range: {self}")
        return self.length << 48 | self.offset << 32 | self.sub << 16 | self.index

    @classmethod
    def decode(cls, value: int) -> "MappingEntry":
        return cls(value & 0xFFFF, value >> 16 & 0xFF, value >> 32 & 0xFFFF, value >> 48 & 0xFFFF)


def mapping_entries(od: ObjectDictionary, objects: Iterable[tuple[int, int]],
                    start_bits: int = 0) -> list[MappingEntry]:
    """Mapping entries placing ``objects`` (index, sub) one after another from ``start_bits``."""
    out, pos = [], start_bits
    for index, sub in objects:
        bits = od.variable(index, sub).data_type.bits
        if bits == 0:
            raise SdoAbortError(A.OBJECT_NOT_MAPPABLE,
                                f"0x{index:04X}/{sub} has no fixed size")
        out.append(MappingEntry(index, sub, pos, bits))
        pos += bits
    return out


def mapping_writes(mapping_index: int, entries: Sequence[MappingEntry]) -> list[tuple[int, int,
                                                                                      bytes]]:
    """The SDO writes (index, sub, data) that configure a mapping object as DS 301 orders them:
    disable (sub 0 := 0), write the entries, enable (sub 0 := n)."""
    u8, u64 = DataType.UNSIGNED8, DataType.UNSIGNED64
    writes = [(mapping_index, 0, encode_value(u8, 0))]
    writes += [(mapping_index, i, encode_value(u64, e.encode()))
               for i, e in enumerate(entries, 1)]
    writes.append((mapping_index, 0, encode_value(u8, len(entries))))
    return writes


def configure_mapping(od: ObjectDictionary, mapping_index: int,
                      entries: Sequence[MappingEntry]) -> None:
    """Write a mapping into the node's own dictionary (its default configuration)."""
    for index, sub, data in mapping_writes(mapping_index, entries):
        od.write_bytes(index, sub, data, check_access=False)


@dataclass(frozen=True)
class CopyPlan:
    """A validated mapping, compiled: one struct over the payload, the keys it copies."""

    struct: struct.Struct
    keys: tuple[Key, ...]
    entries: tuple[MappingEntry, ...]

    def __post_init__(self) -> None:
        # values dict -> tuple of the mapped values, in payload order, in one C call
        keys = self.keys
        if len(keys) == 1:
            k = keys[0]
            getter = lambda values: (values[k],)  # noqa: E731 - itemgetter(k) gives a scalar
        elif keys:
            getter = itemgetter(*keys)
        else:
            getter = lambda values: ()  # noqa: E731
        object.__setattr__(self, "gather", getter)

    @property
    def size(self) -> int:
        """Octets of payload the mapping covers (end of the last mapped object)."""
        return self.struct.size


EMPTY_PLAN = CopyPlan(struct.Struct("<"), (), ())


def build_plan(od: ObjectDictionary, entries: Sequence[MappingEntry], *, transmit: bool,
               max_payload: int = C_DLL_ISOCHR_MAX_PAYL) -> CopyPlan:
    """Validate a mapping against the dictionary and compile it (DS 301 §6.4.2).

    Raises :class:`SdoAbortError`: a missing object or sub-index; OBJECT_NOT_MAPPABLE for an
    object not flagged mappable, not readable (TPDO) / writable (RPDO), of variable size, or
    mapped with a length that is not its type's or off an octet boundary;
    GENERAL_PARAMETER_INCOMPATIBILITY for overlapping entries; PDO_LENGTH_EXCEEDED past
    ``max_payload`` octets.
    """
    placed = []
    for e in entries:
        v = od.variable(e.index, e.sub)  # aborts OBJECT/SUBINDEX_DOES_NOT_EXIST
        where = f"0x{e.index:04X}/{e.sub} {v.name}"
        if not v.pdo:
            raise SdoAbortError(A.OBJECT_NOT_MAPPABLE, f"{where} is not PDO-mappable")
        if transmit and not v.access.readable or not transmit and not v.access.writable:
            raise SdoAbortError(A.OBJECT_NOT_MAPPABLE,
                                f"{where} is {v.access.value}: not for a "
                                f"{'TPDO' if transmit else 'RPDO'}")
        st = STRUCTS.get(v.data_type)
        if st is None:
            raise SdoAbortError(A.OBJECT_NOT_MAPPABLE, f"{where}: {v.data_type.name} has no "
                                "fixed size")
        if e.length != st.size * 8:
            raise SdoAbortError(A.OBJECT_NOT_MAPPABLE, f"{where}: length {e.length} bits, "
                                f"{v.data_type.name} is {st.size * 8}")
        if e.offset % 8:
            raise SdoAbortError(A.OBJECT_NOT_MAPPABLE, f"{where}: bit offset {e.offset} is "
                                "not on an octet boundary")
        placed.append((e.offset // 8, st.size, st.format[-1], (e.index, e.sub), e))
    placed.sort(key=lambda p: p[0])
    fmt, pos = ["<"], 0
    for start, size, code, _, e in placed:
        if start < pos:
            raise SdoAbortError(A.GENERAL_PARAMETER_INCOMPATIBILITY,
                                f"0x{e.index:04X}/{e.sub} at octet {start} overlaps the "
                                f"previous object (ends at {pos})")
        if start > pos:
            fmt.append(f"{start - pos}x")
        fmt.append(code)
        pos = start + size
    if pos > max_payload:
        raise SdoAbortError(A.PDO_LENGTH_EXCEEDED,
                            f"mapping needs {pos} octets, the payload holds {max_payload}")
    return CopyPlan(struct.Struct("".join(fmt)), tuple(p[3] for p in placed),
                    tuple(p[4] for p in placed))


class _PdoChannel:
    """Shared part of TxPdo/RxPdo: follows the channel's mapping object and rebuilds the plan."""

    COMM: int
    MAPPING: int
    TRANSMIT: bool

    def __init__(self, od: ObjectDictionary, channel: int = 0, *,
                 max_payload: int = C_DLL_ISOCHR_MAX_PAYL) -> None:
        self.od = od
        self.channel = channel
        self.comm_index = self.COMM + channel
        self.mapping_index = self.MAPPING + channel
        self.max_payload = max_payload
        entry = od.entry(self.mapping_index)  # aborts if the channel is not declared
        od.entry(self.comm_index)
        self._values = od.values
        od.on_write(self.mapping_index, 0, self._on_count_written)
        for v in entry.subs[1:]:
            od.on_write(self.mapping_index, v.sub, self._on_entry_written)
        self.plan = self._compile(od.values[(self.mapping_index, 0)])  # type: ignore[arg-type]

    def _compile(self, count: int) -> CopyPlan:
        if count == 0:
            return EMPTY_PLAN
        entries = [MappingEntry.decode(self._values[(self.mapping_index, s)])  # type: ignore
                   for s in range(1, count + 1)]
        return build_plan(self.od, entries, transmit=self.TRANSMIT, max_payload=self.max_payload)

    def _on_count_written(self, index: int, sub: int, count: int) -> None:  # type: ignore
        self.plan = self._compile(count)  # raises -> the write of sub 0 is refused

    def _on_entry_written(self, index: int, sub: int, value: int) -> None:  # type: ignore
        if self._values[(self.mapping_index, 0)] != 0:
            raise SdoAbortError(A.UNSUPPORTED_ACCESS,
                                f"0x{index:04X}/{sub}: set NumberOfEntries to 0 before "
                                "changing a mapping entry")

    @property
    def node_id(self) -> int:
        """NodeID_U8 of the communication record: whose PRes (RPDO) / which PReq (TPDO)."""
        return self._values[(self.comm_index, 1)]  # type: ignore[return-value]

    @property
    def mapping_version(self) -> int:
        return self._values[(self.comm_index, 2)]  # type: ignore[return-value]

    @property
    def size(self) -> int:
        """Octets of payload the mapping covers."""
        return self.plan.struct.size

    @property
    def entries(self) -> tuple[MappingEntry, ...]:
        return self.plan.entries


class TxPdo(_PdoChannel):
    """A transmit PDO (0x1800+ch / 0x1A00+ch): dictionary values → PRes/PReq payload."""

    COMM, MAPPING, TRANSMIT = TPDO_COMM, TPDO_MAPPING, True

    def pack_into(self, buf: bytearray | memoryview, offset: int = 0) -> int:
        """Copy the mapped values into ``buf`` at ``offset``; returns the octets written."""
        plan = self.plan
        plan.struct.pack_into(buf, offset, *plan.gather(self._values))
        return plan.struct.size

    def pack(self) -> bytes:
        plan = self.plan
        return plan.struct.pack(*plan.gather(self._values))


class RxPdo(_PdoChannel):
    """A receive PDO (0x1400+ch / 0x1600+ch): PReq/PRes payload → dictionary values.

    Values are stored with their type (the struct decodes them) but without the limit checks
    and write hooks of :meth:`ObjectDictionary.set`: this is the cyclic path. An application
    that must react reads the values after :meth:`unpack_from` returns True.
    """

    COMM, MAPPING, TRANSMIT = RPDO_COMM, RPDO_MAPPING, False

    def __init__(self, od: ObjectDictionary, channel: int = 0, *,
                 max_payload: int = C_DLL_ISOCHR_MAX_PAYL) -> None:
        super().__init__(od, channel, max_payload=max_payload)
        #: payloads shorter than the mapping (DS 301: a PDO length error; the data is dropped)
        self.short_payloads = 0

    def unpack_from(self, buf: bytes | bytearray | memoryview, offset: int = 0,
                    size: int | None = None) -> bool:
        """Copy a received payload into the dictionary; False (and counted) if it is short.

        ``size`` is the payload's length (PReq/PRes Size field); by default the rest of
        ``buf`` after ``offset``. Octets beyond the mapping are ignored.
        """
        plan = self.plan
        if size is None:
            size = len(buf) - offset
        if size < plan.struct.size:
            self.short_payloads += 1
            return False
        self._values.update(zip(plan.keys, plan.struct.unpack_from(buf, offset)))
        return True


# --------------------------------------------------------------------------------------------
# Benchmark: `eplcell bench pdo`
# --------------------------------------------------------------------------------------------
