"""``epl.decode`` on hostile input: a frame or a ``DecodeError``, and what it returns is faithful.

Property, for any input ``data``:

* ``decode(data)`` returns a frame ``f`` or raises :class:`epl.DecodeError` naming a field; any
  other exception is a bug, and so is the catch-all ``DecodeError("frame", ...)`` that decode
  uses to wrap one;
* "same bytes": ``f.encode()`` equals ``data`` over the length of ``f.encode()`` once the
  reserved bits and octets are cleared, where ``data`` is taken as 0 past its end (padding);
* ``decode(f.encode()) == f``.

The reserved bits come from a declaration, not from the codec: the scapy layers name every
reserved field ``reserved*`` (DS 301's "res"), and :func:`reserved_mask` walks the layers of
the re-encoded frame to find their bits. The StatusResponse terminator entry after its
EntryType is treated the same way: the list ends at the first EntryType 0, the rest of that
entry is not read.
"""
from __future__ import annotations

import struct

import pytest

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scapy.fields import ConditionalField, _BitField
from scapy.packet import NoPayload, Packet

import epl
from epl.constants import MessageType
from epl.frames import encode_padded
from epltools.scapy_layers import EPL
from tests.epl.frame_strategies import BY_TYPE, any_frame, sample
from tests.epl.frame_strategies import u8 as fs_u8

SETTINGS = settings(max_examples=400, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
_IGNORED = ("reserved", "terminator")


def reserved_mask(encoded: bytes) -> bytes:
    """One bit set for every bit of ``encoded`` that DS 301 (as the scapy layers declare it)
    calls reserved."""
    mask = bytearray(len(encoded))
    bit = 0
    layer: Packet = EPL(encoded)
    while not isinstance(layer, NoPayload) and type(layer).__name__ != "Padding":
        for f in layer.fields_desc:
            if isinstance(f, ConditionalField):
                if not f._evalcond(layer):
                    continue
                f = f.fld
            value = layer.getfieldval(f.name)
            width = f.size if isinstance(f, _BitField) else 8 * len(f.addfield(layer, b"", value))
            if f.name.startswith(_IGNORED):
                # the terminator's EntryType (its first 16 bits) is what ends the list
                start = bit + 16 if f.name == "terminator" else bit
                for b in range(start, bit + width):
                    mask[b // 8] |= 0x80 >> (b % 8)
            bit += width
        layer = layer.payload
    assert bit % 8 == 0 and bit // 8 == len(encoded), "the scapy layers do not cover the frame"
    return bytes(mask)


def check(data: bytes, *, ethernet: bool = False) -> None:
    try:
        frame = epl.decode(data, ethernet=ethernet)
    except epl.DecodeError as err:
        assert err.field != "frame", f"an internal error leaked as DecodeError: {err}"
        return
    body = data[14:] if ethernet else data
    encoded = frame.encode()
    mask = reserved_mask(encoded)
    seen = body[:len(encoded)].ljust(len(encoded), b"\0")
    cleared = bytes(b & ~m for b, m in zip(seen, mask))
    assert encoded == cleared, (frame, seen.hex(), encoded.hex())
    assert epl.decode(encoded) == frame


message_start = st.sampled_from([int(m) for m in MessageType] + [0x00, 0x02, 0x7F, 0x81, 0x86])


@SETTINGS
@given(st.one_of(st.binary(max_size=1600),
                 st.tuples(message_start, st.binary(max_size=200)).map(
                     lambda t: bytes([t[0]]) + t[1]),
                 st.tuples(st.sampled_from([0x06, 0x86]), st.binary(min_size=2, max_size=2),
                           st.integers(0, 7), st.binary(max_size=300)).map(
                     lambda t: bytes([t[0]]) + t[1] + bytes([t[2]]) + t[3])))
def test_arbitrary_bytes(data: bytes) -> None:
    check(data)


@st.composite
def mutated(draw: st.DrawFn) -> bytes:
    """A valid frame, bare or padded, then up to four mutations; positions lean towards the
    header, where the decoder makes its decisions."""
    frame = draw(any_frame)
    data = bytearray(draw(st.sampled_from([frame.encode, lambda: encode_padded(frame)]))())

    def position() -> int:
        return draw(st.one_of(st.integers(0, min(len(data), 24) - 1),
                              st.integers(0, len(data) - 1)))

    for _ in range(draw(st.integers(0, 4))):
        kind = draw(st.sampled_from(["flip", "poke", "truncate", "extend", "size"]))
        if kind == "flip" and data:
            data[position()] ^= 1 << draw(st.integers(0, 7))
        elif kind == "poke" and data:
            data[position()] = draw(st.one_of(st.sampled_from([0x00, 0xFF]), fs_u8))
        elif kind == "truncate":
            del data[draw(st.integers(0, len(data))):]
        elif kind == "extend":
            data += draw(st.binary(min_size=1, max_size=64))
        elif kind == "size":
            # PReq/PRes Size at 8, SDO SegmentSize at 12, SDO DataSize at 16
            at = draw(st.sampled_from([8, 12, 16]))
            width = 4 if at == 16 else 2
            if len(data) >= at + width:
                value = draw(st.one_of(st.integers(0, len(data)),
                                       st.integers(0, (1 << (8 * width)) - 1)))
                data[at:at + width] = value.to_bytes(width, "little")
    return bytes(data)


@settings(SETTINGS, max_examples=800)
@given(mutated())
def test_mutated_valid_frames(data: bytes) -> None:
    check(data)


@settings(SETTINGS, max_examples=150)
@given(st.binary(min_size=12, max_size=12), st.sampled_from([b"\x88\xab", b"\x08\x00", b""]),
       mutated())
def test_mutated_ethernet_frames(addresses: bytes, ethertype: bytes, body: bytes) -> None:
    check(addresses + ethertype + body, ethernet=True)


@pytest.mark.parametrize("cls", list(BY_TYPE), ids=lambda c: c.__name__)
def test_every_reserved_bit_is_ignored_on_receive(cls: type) -> None:
    """DS 301: reserved bits are sent as 0 and ignored on receive. Setting any one of them in
    a valid frame must decode to the same frame (each bit in turn, for a few frames)."""
    for frame in sample(BY_TYPE[cls], 6, seed=7):
        encoded = frame.encode()
        mask = reserved_mask(encoded)
        for i, m in enumerate(mask):
            for bit in range(8):
                if m >> bit & 1:
                    data = bytearray(encoded)
                    data[i] |= 1 << bit
                    assert epl.decode(bytes(data)) == frame, (i, bit, frame)


def test_reserved_mask_marks_the_declared_reserved_bits() -> None:
    # SoA: octet 0 bit 7, octet 4 bits 3..7 and 0, octet 5, octets 9..45
    mask = reserved_mask(epl.SoA().encode())
    assert mask[0] == 0x80 and mask[4] == 0xF9 and mask[5] == 0xFF
    assert mask[1:4] == bytes(3) and mask[6:9] == bytes(3) and set(mask[9:]) == {0xFF}
    # PRes: octet 4 bits 6, 7 and 1..3, octet 5 bits 6..7, octet 7
    mask = reserved_mask(epl.PRes(src=1, payload=b"ab").encode())
    assert (mask[4], mask[5], mask[7]) == (0xCE, 0xC0, 0xFF) and mask[10:] == bytes(2)
    # StatusResponse: the terminator entry is ignored after its EntryType
    # (at 18..37), and the zeroed entry after it that fills the frame to 58 octets is ignored
    mask = reserved_mask(epl.StatusResponse(src=1).encode())
    assert len(mask) == 58 and mask[18:20] == bytes(2) and set(mask[20:]) == {0xFF}
    assert mask[7:10] == b"\xff" * 3


def test_decode_error_is_the_only_exception_even_for_memoryview_and_bytearray() -> None:
    raw = epl.PReq(dst=1, payload=b"xyz").encode()
    for view in (bytearray(raw), memoryview(raw)):
        assert epl.decode(view) == epl.decode(raw)
    broken = bytearray(raw)
    struct.pack_into("<H", broken, 8, 999)
    for view in (bytes(broken), bytearray(broken), memoryview(bytes(broken))):
        try:
            epl.decode(view)
        except epl.DecodeError as err:
            assert err.field == "PReq.Size"
        else:
            raise AssertionError("Size beyond the captured payload was accepted")
