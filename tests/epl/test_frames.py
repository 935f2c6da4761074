"""Golden vectors: one (frame, wire octets) row per frame type, hand-written from DS 301's
frame tables (offsets in the comments, from the MessageType octet), plus every DecodeError
path with the field it must name.
"""
from __future__ import annotations

import pytest

import epl
from epl.constants import (NMTCommandId, RequestedServiceId, SdoAbortCode, SdoCommandId,
                           SdoSegmentation)
from epl.frames import (ErrorEntry, IdentResponse, NMTCommand, NMTRequest, PReq, PRes, Sdo,
                        SdoCommand, SoA, SoC, StatusResponse, encode_padded, node_list_to_bits)


def h(*groups: str) -> bytes:
    return bytes.fromhex("".join(groups))


Z = "00"
GOLDEN = [
    pytest.param(
        SoC(dst=255, src=240, mc=True, ps=False, net_time=1_700_000_000_123_456_789,
            relative_time=0x0102030405060708),
        h("01 ff f0", Z,            # 0 MessageType SoC, 1 Dst, 2 Src, 3 rsvd
          "80", Z,                  # 4 MC=1 PS=0, 5 rsvd
          "00f15365", "15cd5b07",   # 6 NetTime seconds 0x6553F100, 10 nanoseconds 123456789
          "0807060504030201",       # 14 RelativeTime
          Z * 24),                  # 22..45 rsvd
        id="SoC"),
    pytest.param(
        PReq(dst=1, src=240, ms=False, ea=True, rd=True, pdo_version=0x20,
             payload=b"\xaa\xbb\xcc"),
        h("03 01 f0", Z,            # PReq to CN 1
          "05", Z,                  # 4 EA (bit 2) RD (bit 0)
          "20", Z,                  # 6 PDOVersion 2.0, 7 rsvd
          "0300", "aabbcc"),        # 8 Size 3, 10 payload
        id="PReq"),
    pytest.param(
        PRes(src=2, dst=255, nmt_status=0xFD, ms=True, en=True, rd=True, pr=7, rs=1,
             pdo_version=0x10, payload=b"\x01\x02"),
        h("04 ff 02 fd",            # PRes from CN 2, NMTStatus OPERATIONAL
          "31",                     # 4 MS (bit 5) EN (bit 4) RD (bit 0)
          "39",                     # 5 PR 7 (bits 3..5) RS 1 (bits 0..2)
          "10", Z, "0200", "0102"),
        id="PRes"),
    pytest.param(
        SoA(dst=255, src=240, nmt_status=0x1D, ea=False, er=True,
            requested_service_id=RequestedServiceId.IDENT_REQUEST,
            requested_service_target=3, epl_version=0x20),
        h("05 ff f0 1d",            # SoA, NMTStatus PRE_OPERATIONAL_1
          "02", Z,                  # 4 ER (bit 1)
          "01 03 20",               # 6 IdentRequest, 7 target CN 3, 8 EPLVersion 2.0
          Z * 37),                  # 9..45 rsvd
        id="SoA"),
    pytest.param(
        IdentResponse(src=1, dst=240, en=True, ec=False, pr=3, rs=2, nmt_status=0x1D,
                      epl_version=0x20, feature_flags=0x245, mtu=300, poll_in_size=36,
                      poll_out_size=24, response_time=25_000, device_type=0x000F0191,
                      vendor_id=0x1A, product_code=0x11223344, revision_number=0x00010002,
                      serial_number=0xDEADBEEF, vendor_specific_ext1=0x0102030405060708,
                      verify_configuration_date=0x1234, verify_configuration_time=0x5678,
                      application_sw_date=7, application_sw_time=8,
                      ip_address="192.168.100.1", subnet_mask="255.255.255.0",
                      default_gateway="192.168.100.254", host_name="camera"),
        h("06 f0 01 01",            # ASnd, ServiceID IdentResponse
          "10 1a 1d", Z, "20", Z,   # +0 EN, +1 PR 3 RS 2, +2 NMTStatus, +4 EPLVersion
          "45020000",               # +6 FeatureFlags
          "2c01 2400 1800",         # +10 MTU 300, +12 PollInSize 36, +14 PollOutSize 24
          "a8610000", Z * 2,        # +16 ResponseTime 25000 ns, +20 rsvd
          "91010f00 1a000000 44332211 02000100 efbeadde",  # +22 DeviceType .. +38 Serial
          "0807060504030201",       # +42 VendorSpecificExtension1
          "34120000 78560000 07000000 08000000",  # +50 .. +62 configuration, sw date/time
          "0164a8c0 00ffffff fe64a8c0",  # +66 IP, +70 mask, +74 gateway (UNSIGNED32 LE)
          "63616d657261", Z * 26,   # +78 HostName[32]
          Z * 48),                  # +110 VendorSpecificExtension2[48]
        id="IdentResponse"),
    pytest.param(
        StatusResponse(src=3, dst=240, en=False, ec=True, nmt_status=0xFD,
                       static_error_bit_field=b"\x11" + bytes(7),
                       error_entries=(ErrorEntry(0x1001, 0x8235, 1_700_000_000_000_000_001,
                                                 77),)),
        h("06 f0 03 02",            # ASnd, ServiceID StatusResponse
          "08 00 fd", Z * 3,        # +0 EC (bit 3), +1 PR RS, +2 NMTStatus, +3 rsvd
          "11", Z * 7,              # +6 StaticErrorBitField
          "0110 3582 00f15365 01000000 4d00000000000000",  # +14 entry: type, code, time, add
          Z * 20),                  # terminator
        id="StatusResponse"),
    pytest.param(
        NMTRequest(src=3, dst=240, requested_command_id=NMTCommandId.NMT_RESET_NODE,
                   requested_command_target=3),
        h("06 f0 03 03", "28 03"),  # +0 NMTRequestedCommandID, +1 target
        id="NMTRequest"),
    pytest.param(
        NMTCommand(dst=255, src=240, command_id=NMTCommandId.NMT_START_NODE_EX,
                   command_data=node_list_to_bits({1, 2, 3})),
        h("06 ff f0 04", "41", Z,   # +0 NMTStartNodeEx, +1 rsvd
          "0e", Z * 31),            # +2 node list: bit n = node n
        id="NMTCommand"),
    pytest.param(
        Sdo(dst=1, src=240, receive_sequence_number=5, receive_con=2, send_sequence_number=6,
            send_con=3),
        h("06 01 f0 05", "16 1b", Z * 2),  # RSNR 5 << 2 | RCon 2, SSNR 6 << 2 | SCon 3
        id="Sdo-ack"),
    pytest.param(
        Sdo(dst=1, src=240, receive_con=2, send_sequence_number=1, send_con=2,
            command=SdoCommand(7, SdoCommandId.WRITE_BY_INDEX,
                               payload=b"\x06\x10\x00\x00\xe8\x03\x00\x00")),
        h("06 01 f0 05 02 06", Z * 2,
          Z, "07 00 01 0800", Z * 2,  # +4 rsvd, TID 7, expedited request, WriteByIndex, size 8
          "0610 00 00 e8030000"),     # Index 0x1006, SubIndex 0, rsvd, 1000 µs
        id="Sdo-expedited-write"),
    pytest.param(
        Sdo(dst=2, src=240, receive_sequence_number=1, receive_con=2, send_sequence_number=2,
            send_con=2,
            command=SdoCommand(9, SdoCommandId.WRITE_BY_INDEX,
                               segmentation=SdoSegmentation.INITIATE, data_size=300,
                               payload=b"\x00\x20\x01\x00" + b"\xab" * 4)),
        h("06 02 f0 05 06 0a", Z * 2,
          Z, "09 10 01 0c00", Z * 2,  # Segmentation initiate (bits 4..5 = 1); SegmentSize 12
          "2c010000",                 # DataSize 300 (counted in SegmentSize)
          "0020 01 00 abababab"),
        id="Sdo-initiate"),
    pytest.param(
        Sdo(dst=240, src=1, receive_sequence_number=6, receive_con=2, send_sequence_number=6,
            send_con=2,
            command=SdoCommand(7, SdoCommandId.READ_BY_INDEX, response=True, abort=True,
                               payload=(SdoAbortCode.OBJECT_DOES_NOT_EXIST).to_bytes(4,
                                                                                     "little"))),
        h("06 f0 01 05 1a 1a", Z * 2,
          Z, "07 c0 02 0400", Z * 2,  # Response (bit 7) Abort (bit 6), ReadByIndex, size 4
          "00000206"),                # abort code 0x06020000
        id="Sdo-abort"),
]


@pytest.mark.parametrize(("frame", "wire"), GOLDEN)
def test_encode_gives_the_golden_octets(frame: epl.Frame, wire: bytes) -> None:
    assert frame.encode() == wire
    buf = bytearray(b"\xee" * (len(wire) + 7))
    assert frame.encode_into(buf, 7) == len(wire)
    assert bytes(buf[7:]) == wire  # every octet written, reserved ones as 0


@pytest.mark.parametrize(("frame", "wire"), GOLDEN)
def test_decode_of_the_golden_octets(frame: epl.Frame, wire: bytes) -> None:
    assert epl.decode(wire) == frame
    eth = (b"\x01\x11\x1e\x00\x00\x04" + bytes(6) + b"\x88\xab" + encode_padded(frame))
    if not isinstance(frame, (NMTRequest, NMTCommand)):  # their data runs into the padding
        assert epl.decode(eth, ethernet=True) == frame
    assert type(epl.decode(wire)) is type(frame)


def test_frames_of_different_types_never_compare_equal() -> None:
    assert SoA() != SoC() and hash(SoA()) == hash(tuple(SoA()))


def _err(data: bytes, *, ethernet: bool = False) -> str:
    with pytest.raises(epl.DecodeError) as info:
        epl.decode(data, ethernet=ethernet)
    return info.value.field


def _with(wire: bytes, at: int, octets: str) -> bytes:
    raw = bytearray(wire)
    new = bytes.fromhex(octets)
    raw[at:at + len(new)] = new
    return bytes(raw)


WIRE = {p.id: p.values[1] for p in GOLDEN}


@pytest.mark.parametrize(("data", "field"), [
    # truncated
    (b"", "MessageType"), (b"\x01\xff", "MessageType"),
    (WIRE["SoC"][:21], "SoC"), (WIRE["PReq"][:9], "PReq"), (WIRE["PRes"][:9], "PRes"),
    (WIRE["SoA"][:8], "SoA"), (WIRE["NMTRequest"][:3], "ASnd"),
    (WIRE["IdentResponse"][:161], "IdentResponse"),
    (WIRE["StatusResponse"][:17], "StatusResponse"),
    (WIRE["StatusResponse"][:30], "StatusResponse.ErrorEntry"),  # entry cut after 12 octets
    (WIRE["NMTRequest"][:5], "NMTRequest"), (WIRE["NMTCommand"][:5], "NMTCommand"),
    (WIRE["Sdo-ack"][:7], "Sdo.SequenceLayer"),
    # Size beyond the captured payload, or beyond the isochronous maximum
    (_with(WIRE["PReq"], 8, "0400"), "PReq.Size"), (_with(WIRE["PRes"], 8, "ff00"), "PRes.Size"),
    (_with(WIRE["PReq"], 8, "d305") + bytes(1491), "PReq.Size"),  # 1491 > 1490
    # unknown codes
    (b"\x02\xff\xf0" + bytes(43), "MessageType"), (b"\x0d\xff\xf0" + bytes(43), "MessageType"),
    (_with(WIRE["NMTRequest"], 3, "07"), "ASnd.ServiceID"),
    (_with(WIRE["SoA"], 6, "06"), "SoA.RequestedServiceID"),
    (_with(WIRE["NMTRequest"], 4, "20"), "NMTRequest.NMTRequestedCommandID"),
    (_with(WIRE["NMTCommand"], 4, "2d"), "NMTCommand.NMTCommandId"),
    (_with(WIRE["Sdo-expedited-write"], 11, "7f"), "Sdo.CommandID"),
    # inconsistent SDO lengths
    (_with(WIRE["Sdo-expedited-write"], 12, "0900"), "Sdo.SegmentSize"),  # 9 > 8 captured
    (_with(WIRE["Sdo-initiate"], 12, "0300"), "Sdo.SegmentSize"),  # no room for DataSize
    (_with(WIRE["Sdo-initiate"], 16, "07000000"), "Sdo.DataSize"),  # 7 < 8 octets here
    # out-of-range time stamps
    (_with(WIRE["SoC"], 10, "00ca9a3b"), "SoC.NetTime"),  # 10^9 ns
    (_with(WIRE["StatusResponse"], 26, "00ca9a3b"), "StatusResponse.ErrorEntry.TimeStamp"),
], ids=lambda v: v if isinstance(v, str) else None)
def test_decode_errors_name_the_field(data: bytes, field: str) -> None:
    assert _err(data) == field


def test_ethernet_decode_errors_name_the_field() -> None:
    assert _err(bytes(13), ethernet=True) == "Ethernet"
    assert _err(bytes(12) + b"\x08\x00" + WIRE["SoA"], ethernet=True) == "Ethernet.EtherType"
    assert _err(bytes(12) + b"\x88\xab" + WIRE["SoA"][:8], ethernet=True) == "SoA"


def test_decode_ignores_padding_and_reserved_bits() -> None:
    assert epl.decode(WIRE["SoA"][:9]) == epl.decode(WIRE["SoA"])  # short SoA of older stacks
    assert epl.decode(_with(WIRE["PRes"], 0, "84")) == GOLDEN[2].values[0]  # bit 7 of octet 0
    assert epl.decode(WIRE["StatusResponse"] + bytes(15)) == GOLDEN[5].values[0]


def test_encode_refuses_out_of_range_fields() -> None:
    for bad in (PRes(src=1, pr=8), Sdo(1, 240, receive_sequence_number=64),
                Sdo(1, 240, command=SdoCommand(1, SdoCommandId.WRITE_BY_INDEX,
                                               segmentation=SdoSegmentation.INITIATE)),
                StatusResponse(src=1, error_entries=(ErrorEntry(0, 1),)),
                IdentResponse(src=1, host_name="x" * 33), SoC(relative_time=1 << 64)):
        with pytest.raises(ValueError):
            bad.encode()
