"""PDO mapping: DS 301 entry encoding, validation with abort codes, the compiled copy plans."""
from __future__ import annotations

import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from epl.constants import SdoAbortCode as A
from epl.od import Access, DataType, ObjectDictionary, var
from epl.pdo import (
    RPDO_MAPPING,
    TPDO_MAPPING,
    MappingEntry,
    RxPdo,
    TxPdo,
    configure_mapping,
    mapping_entries,
    mapping_writes,
)
from epl.profiles import DeviceIdentity, cn_communication
from epl.sdo.errors import SdoAbortError
from epltools.bench.pdo import benchmark

T = DataType
APP = [
    var(0x2000, "BallX_U16", T.UNSIGNED16, Access.RW, 0, pdo=True),
    var(0x2001, "BallY_U16", T.UNSIGNED16, Access.RW, 0, pdo=True),
    var(0x2002, "Stamp_U64", T.UNSIGNED64, Access.RW, 0, pdo=True),
    var(0x2003, "Angle_R32", T.REAL32, Access.RW, 0.0, pdo=True),
    var(0x2004, "Offset_I8", T.INTEGER8, Access.RW, 0, pdo=True),
    var(0x2005, "Ready_BOOL", T.BOOLEAN, Access.RW, False, pdo=True),
    var(0x2006, "Param_U8", T.UNSIGNED8, Access.RW, 0),  # not mappable
    var(0x2007, "Status_U8", T.UNSIGNED8, Access.RO, 5, pdo=True),  # TPDO only
    var(0x2008, "Name_VS", T.VISIBLE_STRING, Access.RW, "x", pdo=True),  # variable size
]


def cn_od() -> ObjectDictionary:
    return ObjectDictionary(cn_communication(1, DeviceIdentity()) + APP, node_id=1)


def abort_code(fn, *args, **kw) -> int:
    with pytest.raises(SdoAbortError) as exc:
        fn(*args, **kw)
    return exc.value.code


def test_mapping_entry_bit_layout():
    # Length 63..48, Offset 47..32, SubIndex 23..16, Index 15..0 (DS 301 §6.4.2)
    e = MappingEntry(0x6000, 0x01, 0x0010, 0x0008)
    assert e.encode() == 0x0008_0010_0001_6000
    assert MappingEntry.decode(0x0008_0010_0001_6000) == e
    assert MappingEntry.decode(0xFFFF_0000_0000_0000 | e.encode()).length == 0xFFFF


@given(st.integers(0, 0xFFFF), st.integers(0, 0xFF), st.integers(0, 0xFFFF),
       st.integers(0, 0xFFFF))
def test_mapping_entry_roundtrip(index, sub, offset, length):
    e = MappingEntry(index, sub, offset, length)
    assert MappingEntry.decode(e.encode()) == e


def test_consecutive_entries_and_sdo_write_order():
    od = cn_od()
    es = mapping_entries(od, [(0x2000, 0), (0x2002, 0), (0x2004, 0)])
    assert [(e.offset, e.length) for e in es] == [(0, 16), (16, 64), (80, 8)]
    w = mapping_writes(0x1A00, es)
    assert w[0] == (0x1A00, 0, b"\x00") and w[-1] == (0x1A00, 0, b"\x03")
    assert w[2] == (0x1A00, 2, struct.pack("<Q", es[1].encode()))


def test_tx_rx_copy_through_a_payload():
    cam, mn = cn_od(), cn_od()
    objs = [(0x2000, 0), (0x2001, 0), (0x2002, 0), (0x2003, 0), (0x2004, 0), (0x2005, 0)]
    configure_mapping(cam, TPDO_MAPPING, mapping_entries(cam, objs))
    configure_mapping(mn, RPDO_MAPPING, mapping_entries(mn, objs))
    tx, rx = TxPdo(cam), RxPdo(mn)
    assert tx.size == rx.size == 2 + 2 + 8 + 4 + 1 + 1
    for (i, s), v in zip(objs, [64, 127, 1_700_000_000_123_456_789, 12.5, -7, True]):
        cam.set(i, s, v)
    buf = bytearray(100)
    assert tx.pack_into(buf, 10) == 18
    assert buf[10:12] == (64).to_bytes(2, "little")
    assert rx.unpack_from(buf, 10, 18)
    assert [mn.get(i, s) for i, s in objs] == [64, 127, 1_700_000_000_123_456_789, 12.5, -7,
                                               True]
    assert type(mn.get(0x2005)) is bool and type(mn.get(0x2003)) is float
    # a short payload is a PDO length error: counted, nothing written
    cam.set(0x2000, 0, 1)
    tx.pack_into(buf, 10)
    assert not rx.unpack_from(buf, 10, 17)
    assert rx.short_payloads == 1 and mn.get(0x2000) == 64
    assert tx.pack() == bytes(buf[10:28])


def test_gaps_are_zero_and_offsets_honoured():
    od = cn_od()
    configure_mapping(od, TPDO_MAPPING, [MappingEntry(0x2001, 0, 32, 16),
                                         MappingEntry(0x2000, 0, 0, 16)])
    tx = TxPdo(od)
    od.set(0x2000, 0, 0x1111)
    od.set(0x2001, 0, 0x2222)
    buf = bytearray(b"\xee" * 8)
    tx.pack_into(buf)
    assert bytes(buf[:6]) == bytes.fromhex("1111 0000 2222")


def test_validation_abort_codes():
    od = cn_od()
    TxPdo(od), RxPdo(od)

    def enable(mapping, entries):
        for i, e in enumerate(entries, 1):
            od.write_bytes(mapping, i, struct.pack("<Q", e.encode()))
        od.write_bytes(mapping, 0, bytes([len(entries)]))

    def code(mapping, *entries):
        od.write_bytes(mapping, 0, b"\x00")
        return abort_code(enable, mapping, list(entries))

    assert code(TPDO_MAPPING, MappingEntry(0x2100, 0, 0, 8)) == A.OBJECT_DOES_NOT_EXIST
    assert code(TPDO_MAPPING, MappingEntry(0x1018, 7, 0, 32)) == A.SUBINDEX_DOES_NOT_EXIST
    assert code(TPDO_MAPPING, MappingEntry(0x2006, 0, 0, 8)) == A.OBJECT_NOT_MAPPABLE
    assert code(TPDO_MAPPING, MappingEntry(0x2000, 0, 0, 8)) == A.OBJECT_NOT_MAPPABLE  # length
    assert code(TPDO_MAPPING, MappingEntry(0x2000, 0, 4, 16)) == A.OBJECT_NOT_MAPPABLE  # bits
    assert code(TPDO_MAPPING, MappingEntry(0x2008, 0, 0, 8)) == A.OBJECT_NOT_MAPPABLE
    assert code(RPDO_MAPPING, MappingEntry(0x2007, 0, 0, 8)) == A.OBJECT_NOT_MAPPABLE  # ro
    assert code(TPDO_MAPPING, MappingEntry(0x2000, 0, 0, 16),
                MappingEntry(0x2001, 0, 8, 16)) == A.GENERAL_PARAMETER_INCOMPATIBILITY
    assert code(TPDO_MAPPING, MappingEntry(0x2002, 0, 1484 * 8, 64)) == A.PDO_LENGTH_EXCEEDED
    # a refused enable leaves the mapping disabled
    assert od.get(TPDO_MAPPING, 0) == 0
    # the TPDO may map a read-only status object
    od.write_bytes(TPDO_MAPPING, 1, struct.pack("<Q", MappingEntry(0x2007, 0, 0, 8).encode()))
    od.write_bytes(TPDO_MAPPING, 0, b"\x01")
    # entries may change only while the mapping is disabled (sub 0 = 0)
    assert abort_code(od.write_bytes, TPDO_MAPPING, 1, bytes(8)) == A.UNSUPPORTED_ACCESS
    assert abort_code(od.write_bytes, TPDO_MAPPING, 0, bytes([33])) == A.VALUE_TOO_HIGH


def test_plan_rebuilt_when_mapping_rewritten():
    od = cn_od()
    tx = TxPdo(od)
    assert tx.size == 0 and tx.pack() == b""
    configure_mapping(od, TPDO_MAPPING, mapping_entries(od, [(0x2004, 0)]))
    od.set(0x2004, 0, -1)
    assert tx.pack() == b"\xff"
    configure_mapping(od, TPDO_MAPPING, mapping_entries(od, [(0x2000, 0), (0x2004, 0)]))
    assert tx.size == 3 and tx.pack() == b"\x00\x00\xff"
    assert tx.node_id == 0 and tx.mapping_version == 0


def test_benchmark_runs():
    r = benchmark(10, iterations=200, repeats=1)
    assert r["objects"] == 10 and r["payload_octets"] > 10
    assert r["pack_us_median"] > 0 and r["unpack_us_median"] > 0
