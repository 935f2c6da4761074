"""POWERLINK frames (EPSG DS 301 V1.x, §4.6.1.1 and §7.3.3) and their fast codec.

Each frame type is declared once: an immutable, typed ``NamedTuple`` (cheap to build on the
cycle's hot path, a few hundred ns) plus one pre-compiled ``struct.Struct`` holding its fixed
header. Bytes here are the POWERLINK frame itself, starting at the MessageType octet: what follows
the Ethernet header (EtherType 0x88AB) and what a POWERLINK/UDP datagram carries. ``encode()``
gives the frame without Ethernet padding; the raw transport pads to the 60-octet minimum, and
``decode`` ignores any padding after the frame. Reserved bits are sent as 0 and ignored on
receive, as DS 301 asks.

Offsets in the comments are octets from the start of the POWERLINK frame, as in DS 301 and in
Wireshark's ``epl`` dissector, whose field names (``epl.pres.rs`` ...) are given beside them.
"""
from __future__ import annotations

import socket
import struct
from typing import NamedTuple, Union

from epl.constants import (
    ETH_HEADER_LEN,
    ETHERTYPE_EPL,
    MessageType,
    NMTCommandId,
    NodeId,
    RequestedServiceId,
    SdoCommandId,
    SdoSegmentation,
    ServiceId,
)

MN = int(NodeId.MN_DEFAULT)
BROADCAST = int(NodeId.BROADCAST)
#: EPLVersion 2.0 as carried in SoA and IdentResponse (high nibble major, low nibble minor)
EPL_VERSION_2_0 = 0x20


class DecodeError(ValueError):
    """A byte string that is not a valid POWERLINK frame; ``field`` names the offending field."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


#: builds a frame from its field values without the NamedTuple's Python-level __new__ (the
#: decoders call it on the cycle's hot path; the values are already checked)
_new = tuple.__new__


def _out_of_range(frame: tuple, exc: struct.error) -> ValueError:
    return ValueError(f"{type(frame).__name__}: a field is out of range ({exc})")


def _check_len(data: bytes | memoryview, need: int, field: str) -> None:
    if len(data) < need:
        raise DecodeError(field, f"frame truncated: {len(data)} octets, need {need}")


# --------------------------------------------------------------------------------------------
# Isochronous and SoA frames
# --------------------------------------------------------------------------------------------

# 0 MessageType | 1 Dst | 2 Src | 3 rsvd | 4 flags MC PS | 5 rsvd | 6 NetTime s | 10 NetTime ns
# | 14 RelativeTime (µs) | 22..45 rsvd
_SOC = struct.Struct("<BBBxBxIIQ")
#: sent with DS 301's reserved tail: a SoC is 46 octets, also in a POWERLINK/UDP datagram
_SOC_TX = struct.Struct(_SOC.format + "24x")
#: the length DS 301 gives SoC and SoA (what fills a minimum Ethernet frame)
SOC_SOA_LEN = 46
assert _SOC_TX.size == SOC_SOA_LEN and _SOC.size == 22
_soc_pack = _SOC_TX.pack
_soc_unpack = _SOC.unpack_from
SOC_MC = 0x80  # epl.soc.mc
SOC_PS = 0x40  # epl.soc.ps


class SoC(NamedTuple):
    """Start of Cycle, multicast by the MN at the start of every cycle (DS 301 §4.6.1.1.2)."""

    dst: int = BROADCAST
    src: int = MN
    mc: bool = False  # multiplexed cycle completed
    ps: bool = False  # prescaled slot
    net_time: int = 0  # NetTime, ns since the epoch (sent as IEEE 1588 seconds + nanoseconds)
    relative_time: int = 0  # RelativeTime, µs since the first SoC

    MESSAGE_TYPE = MessageType.SOC

    def encode(self) -> bytes:
        dst, src, mc, ps, net_time, rel = self
        s, ns = divmod(net_time, 1_000_000_000)
        try:
            return _soc_pack(0x01, dst, src, (SOC_MC if mc else 0) | (SOC_PS if ps else 0),
                             s, ns, rel)
        except struct.error as exc:
            raise _out_of_range(self, exc) from exc

    def encode_into(self, buf: bytearray | memoryview, offset: int = 0) -> int:
        dst, src, mc, ps, net_time, rel = self
        s, ns = divmod(net_time, 1_000_000_000)
        _SOC_TX.pack_into(buf, offset, 0x01, dst, src,
                          (SOC_MC if mc else 0) | (SOC_PS if ps else 0), s, ns, rel)
        return _SOC_TX.size

    @classmethod
    def _decode(cls, data: bytes | memoryview) -> "SoC":
        if len(data) < 22:
            raise DecodeError("SoC", f"frame truncated: {len(data)} octets, need 22")
        _, dst, src, flags, s, ns, rel = _soc_unpack(data)
        if ns >= 1_000_000_000:
            raise DecodeError("SoC.NetTime", f"nanoseconds {ns} not below 10^9")
        return _new(cls, (dst, src, flags & SOC_MC != 0, flags & SOC_PS != 0,
                          s * 1_000_000_000 + ns, rel))


# 0 MessageType | 1 Dst | 2 Src | 3 rsvd | 4 flags MS EA RD | 5 rsvd | 6 PDOVersion | 7 rsvd
# | 8 Size | 10 payload
_PREQ = struct.Struct("<BBBxBxBxH")
_preq_pack = _PREQ.pack
_preq_unpack = _PREQ.unpack_from
PREQ_MS = 0x20  # epl.preq.ms
PREQ_EA = 0x04  # epl.preq.ea
PREQ_RD = 0x01  # epl.preq.rd
#: DS 301 C_DLL_ISOCHR_MAX_PAYL
MAX_PDO_PAYLOAD = 1490


class PReq(NamedTuple):
    """Poll Request, unicast MN → CN, carrying the CN's RPDO (DS 301 §4.6.1.1.3)."""

    dst: int
    src: int = MN
    ms: bool = False  # multiplexed slot
    ea: bool = False  # exception acknowledge
    rd: bool = False  # ready: payload valid (MN is OPERATIONAL)
    pdo_version: int = 0
    payload: bytes = b""

    MESSAGE_TYPE = MessageType.PREQ

    def encode(self) -> bytes:
        dst, src, ms, ea, rd, ver, payload = self
        try:
            return _preq_pack(0x03, dst, src, (PREQ_MS if ms else 0) | (PREQ_EA if ea else 0)
                              | (PREQ_RD if rd else 0), ver, len(payload)) + payload
        except struct.error as exc:
            raise _out_of_range(self, exc) from exc

    def encode_into(self, buf: bytearray | memoryview, offset: int = 0) -> int:
        dst, src, ms, ea, rd, ver, payload = self
        n = len(payload)
        _PREQ.pack_into(buf, offset, 0x03, dst, src, (PREQ_MS if ms else 0)
                        | (PREQ_EA if ea else 0) | (PREQ_RD if rd else 0), ver, n)
        buf[offset + 10:offset + 10 + n] = payload
        return 10 + n

    @classmethod
    def _decode(cls, data: bytes | memoryview) -> "PReq":
        if len(data) < 10:
            raise DecodeError("PReq", f"frame truncated: {len(data)} octets, need 10")
        _, dst, src, f1, ver, size = _preq_unpack(data)
        if size > MAX_PDO_PAYLOAD or 10 + size > len(data):
            _check_payload(data, size, "PReq.Size")
        return _new(cls, (dst, src, f1 & PREQ_MS != 0, f1 & PREQ_EA != 0, f1 & PREQ_RD != 0,
                          ver, bytes(data[10:10 + size])))


# 0 MessageType | 1 Dst | 2 Src | 3 NMTStatus | 4 flags MS EN RD | 5 flags PR RS | 6 PDOVersion
# | 7 rsvd | 8 Size | 10 payload
_PRES = struct.Struct("<BBBBBBBxH")
_pres_pack = _PRES.pack
_pres_unpack = _PRES.unpack_from
PRES_MS = 0x20  # epl.pres.ms
PRES_EN = 0x10  # epl.pres.en
PRES_RD = 0x01  # epl.pres.rd


class PRes(NamedTuple):
    """Poll Response, multicast by a CN (and the MN) with its TPDO (DS 301 §4.6.1.1.4)."""

    src: int
    dst: int = BROADCAST
    nmt_status: int = 0  # NMT state of the sender (NMTState code)
    ms: bool = False
    en: bool = False  # exception new
    rd: bool = False  # ready: payload valid (sender is OPERATIONAL)
    pr: int = 0  # priority of the pending asynchronous request, 0..7
    rs: int = 0  # request to send: number of pending asynchronous frames, 0..7
    pdo_version: int = 0
    payload: bytes = b""

    MESSAGE_TYPE = MessageType.PRES

    def encode(self) -> bytes:
        src, dst, stat, ms, en, rd, pr, rs, ver, payload = self
        if not (0 <= pr <= 7 and 0 <= rs <= 7):
            _pr_rs(pr, rs)  # raises the ValueError
        try:
            return _pres_pack(0x04, dst, src, stat, (PRES_MS if ms else 0)
                              | (PRES_EN if en else 0) | (PRES_RD if rd else 0),
                              pr << 3 | rs, ver, len(payload)) + payload
        except struct.error as exc:
            raise _out_of_range(self, exc) from exc

    def encode_into(self, buf: bytearray | memoryview, offset: int = 0) -> int:
        src, dst, stat, ms, en, rd, pr, rs, ver, payload = self
        n = len(payload)
        _PRES.pack_into(buf, offset, 0x04, dst, src, stat, (PRES_MS if ms else 0)
                        | (PRES_EN if en else 0) | (PRES_RD if rd else 0), _pr_rs(pr, rs),
                        ver, n)
        buf[offset + 10:offset + 10 + n] = payload
        return 10 + n

    @classmethod
    def _decode(cls, data: bytes | memoryview) -> "PRes":
        if len(data) < 10:
            raise DecodeError("PRes", f"frame truncated: {len(data)} octets, need 10")
        _, dst, src, stat, f1, f2, ver, size = _pres_unpack(data)
        if size > MAX_PDO_PAYLOAD or 10 + size > len(data):
            _check_payload(data, size, "PRes.Size")
        return _new(cls, (src, dst, stat, f1 & PRES_MS != 0, f1 & PRES_EN != 0,
                          f1 & PRES_RD != 0, f2 >> 3 & 7, f2 & 7, ver,
                          bytes(data[10:10 + size])))


def _pr_rs(pr: int, rs: int) -> int:
    if not (0 <= pr <= 7 and 0 <= rs <= 7):
        raise ValueError(f"PR {pr} / RS {rs} out of range 0..7")
    return (pr << 3) | rs


def _check_payload(data: bytes | memoryview, size: int, field: str) -> None:
    if size > MAX_PDO_PAYLOAD:
        raise DecodeError(field, f"{size} exceeds the isochronous maximum {MAX_PDO_PAYLOAD}")
    if 10 + size > len(data):
        raise DecodeError(field, f"{size} exceeds the {len(data) - 10} payload octets captured")


# 0 MessageType | 1 Dst | 2 Src | 3 NMTStatus | 4 flags EA ER | 5 rsvd | 6 RequestedServiceID
# | 7 RequestedServiceTarget | 8 EPLVersion | 9..45 rsvd
_SOA = struct.Struct("<BBBBBxBBB")
#: sent with the reserved tail: Wireshark reads past octet 8 and calls a shorter SoA malformed
_SOA_TX = struct.Struct(_SOA.format + "37x")
assert _SOA_TX.size == SOC_SOA_LEN and _SOA.size == 9
_soa_pack = _SOA_TX.pack
_soa_unpack = _SOA.unpack_from
SOA_EA = 0x04  # epl.soa.ea
SOA_ER = 0x02  # epl.soa.er
_SOA_SERVICES = {int(s): s for s in RequestedServiceId}  # dict lookup: faster than Enum()


class SoA(NamedTuple):
    """Start of Asynchronous phase, multicast by the MN; invites one node to send (§4.6.1.1.5)."""

    dst: int = BROADCAST
    src: int = MN
    nmt_status: int = 0
    ea: bool = False  # exception acknowledge
    er: bool = False  # exception reset
    requested_service_id: int = RequestedServiceId.NO_SERVICE
    requested_service_target: int = 0  # node ID invited to send, 0 = none
    epl_version: int = EPL_VERSION_2_0

    MESSAGE_TYPE = MessageType.SOA

    def encode(self) -> bytes:
        dst, src, stat, ea, er, svid, target, ver = self
        try:
            return _soa_pack(0x05, dst, src, stat, (SOA_EA if ea else 0) | (SOA_ER if er else 0),
                             svid, target, ver)
        except struct.error as exc:
            raise _out_of_range(self, exc) from exc

    def encode_into(self, buf: bytearray | memoryview, offset: int = 0) -> int:
        dst, src, stat, ea, er, svid, target, ver = self
        _SOA_TX.pack_into(buf, offset, 0x05, dst, src, stat,
                          (SOA_EA if ea else 0) | (SOA_ER if er else 0), svid, target, ver)
        return _SOA_TX.size

    @classmethod
    def _decode(cls, data: bytes | memoryview) -> "SoA":
        if len(data) < 9:
            raise DecodeError("SoA", f"frame truncated: {len(data)} octets, need 9")
        _, dst, src, stat, f1, svid, target, ver = _soa_unpack(data)
        service = _SOA_SERVICES.get(svid)
        if service is None:
            raise DecodeError("SoA.RequestedServiceID", f"unknown service 0x{svid:02X}")
        return _new(cls, (dst, src, stat, f1 & SOA_EA != 0, f1 & SOA_ER != 0, service, target,
                          ver))


# --------------------------------------------------------------------------------------------
# ASnd frames: 0 MessageType | 1 Dst | 2 Src | 3 ServiceID | 4 service payload
# Offsets below are from the start of the service payload (add 4 for the frame).
# --------------------------------------------------------------------------------------------

_ASND = struct.Struct("<BBBB")
ASND_EN = 0x10  # epl.asnd.ires.en / epl.asnd.sres.en
ASND_EC = 0x08  # epl.asnd.ires.ec / epl.asnd.sres.ec

# 0 flags EN EC | 1 flags PR RS | 2 NMTStatus | 3 rsvd | 4 EPLVersion | 5 rsvd | 6 FeatureFlags
# | 10 MTU | 12 PollInSize | 14 PollOutSize | 16 ResponseTime | 20 rsvd | 22 DeviceType
# | 26 VendorId | 30 ProductCode | 34 RevisionNumber | 38 SerialNumber | 42 VendorSpecificExt1
# | 50 VerifyConfigurationDate | 54 VerifyConfigurationTime | 58 ApplicationSwDate
# | 62 ApplicationSwTime | 66 IPAddress | 70 SubnetMask | 74 DefaultGateway | 78 HostName[32]
# | 110 VendorSpecificExt2[48]
_IDENT = struct.Struct("<BBBxBxIHHHIxxIIIIIQIIII4s4s4s32s48s")
assert _IDENT.size == 158


class IdentResponse(NamedTuple):
    """ASnd IdentResponse: a CN's identity and timing, answer to SoA IdentRequest (§7.3.3.2)."""

    src: int
    dst: int = MN
    en: bool = False
    ec: bool = False
    pr: int = 0
    rs: int = 0
    nmt_status: int = 0
    epl_version: int = EPL_VERSION_2_0
    feature_flags: int = 0  # NMT_FeatureFlags_U32 (0x1F82)
    mtu: int = 300  # NMT_CycleTiming_REC.AsyncMTU_U16
    poll_in_size: int = 0  # PReqActPayloadLimit_U16
    poll_out_size: int = 0  # PResActPayloadLimit_U16
    response_time: int = 0  # PResMaxLatency_U32, ns
    device_type: int = 0  # NMT_DeviceType_U32 (0x1000)
    vendor_id: int = 0  # 0x1018/1
    product_code: int = 0  # 0x1018/2
    revision_number: int = 0  # 0x1018/3
    serial_number: int = 0  # 0x1018/4
    vendor_specific_ext1: int = 0
    verify_configuration_date: int = 0  # 0x1020/1
    verify_configuration_time: int = 0  # 0x1020/2
    application_sw_date: int = 0  # 0x1F52/1
    application_sw_time: int = 0  # 0x1F52/2
    ip_address: str = "0.0.0.0"
    subnet_mask: str = "0.0.0.0"
    default_gateway: str = "0.0.0.0"
    host_name: str = ""  # up to 32 octets, latin-1
    vendor_specific_ext2: bytes = bytes(48)

    MESSAGE_TYPE = MessageType.ASND
    SERVICE_ID = ServiceId.IDENT_RESPONSE

    def encode_into(self, buf: bytearray | memoryview, offset: int = 0) -> int:
        _ASND.pack_into(buf, offset, 0x06, self.dst, self.src, 0x01)
        if len(self.vendor_specific_ext2) != 48:
            raise ValueError("IdentResponse.vendor_specific_ext2 must be 48 octets")
        _IDENT.pack_into(
            buf, offset + 4, *_response_flags(self), self.epl_version, self.feature_flags,
            self.mtu, self.poll_in_size, self.poll_out_size, self.response_time,
            self.device_type, self.vendor_id, self.product_code, self.revision_number,
            self.serial_number, self.vendor_specific_ext1, self.verify_configuration_date,
            self.verify_configuration_time, self.application_sw_date,
            self.application_sw_time, _ip(self.ip_address), _ip(self.subnet_mask),
            _ip(self.default_gateway), _host(self.host_name), self.vendor_specific_ext2)
        return 4 + _IDENT.size

    @classmethod
    def _decode_service(cls, dst: int, src: int, body: bytes | memoryview) -> "IdentResponse":
        _check_len(body, _IDENT.size, "IdentResponse")
        (f1, f2, stat, ver, feat, mtu, pin, pout, resp, dev, vid, pc, rev, sn, ext1, cd, ct,
         ad, at, ip, mask, gw, host, ext2) = _IDENT.unpack_from(body)
        return cls(src, dst, *_response_header(f1, f2), stat, ver, feat, mtu, pin, pout, resp,
                   dev, vid, pc, rev, sn, ext1, cd, ct, ad, at, _ip_str(ip), _ip_str(mask),
                   _ip_str(gw), host.rstrip(b"\0").decode("latin-1"), ext2)


def _response_flags(r: "IdentResponse | StatusResponse") -> tuple[int, int, int]:
    """Octets 0-2 of an IdentResponse or StatusResponse, which share them (§7.3.3.2.1,
    §7.3.3.3.1): EN | EC, PR | RS, NMTStatus."""
    return ((ASND_EN if r.en else 0) | (ASND_EC if r.ec else 0), _pr_rs(r.pr, r.rs),
            r.nmt_status)


def _response_header(f1: int, f2: int) -> tuple[bool, bool, int, int]:
    """EN, EC, PR, RS from octets 0 and 1 of an IdentResponse or StatusResponse."""
    return bool(f1 & ASND_EN), bool(f1 & ASND_EC), (f2 >> 3) & 7, f2 & 7


def _ip(text: str) -> bytes:
    # an UNSIGNED32 like every field: little-endian on the wire (Wireshark reads it so).
    # inet_pton: strict dotted quad like ipaddress, ten times faster
    try:
        return socket.inet_pton(socket.AF_INET, text)[::-1]
    except (OSError, TypeError) as exc:
        raise ValueError(f"IdentResponse: {text!r} is not an IPv4 address") from exc


def _ip_str(raw: bytes) -> str:
    return socket.inet_ntop(socket.AF_INET, bytes(raw[::-1]))


def _host(name: str) -> bytes:
    raw = name.encode("latin-1")
    if len(raw) > 32:
        raise ValueError("IdentResponse.host_name longer than 32 octets")
    return raw


# 0 EntryType | 2 ErrorCode | 4 TimeStamp s | 8 TimeStamp ns | 12 AdditionalInformation
_ERR_ENTRY = struct.Struct("<HHIIQ")


class ErrorEntry(NamedTuple):
    """One entry of the StatusResponse error list (DS 301 §6.5.8.1, ERR_History_ADOM)."""

    entry_type: int  # bit 15 manufacturer, 14 status/history, 12..13 mode, 0..11 profile
    error_code: int
    time_stamp: int = 0  # NetTime of the event, ns
    additional_information: int = 0


# 0 flags EN EC | 1 flags PR RS | 2 NMTStatus | 3 rsvd[3] | 6 StaticErrorBitField[8]
# | 14 ErrorEntry[20] ... terminated by an entry with EntryType 0
_STATUS = struct.Struct("<BBB3x8s")
#: entries that fit one ASnd frame (C_DLL_MAX_ASND_PAYL 1492 minus the 14-octet header)
MAX_ERROR_ENTRIES = (1492 - _STATUS.size) // _ERR_ENTRY.size
#: the shortest StatusResponse sent: ASnd header, status header and two error entries (one
#: entry and the terminator), 58 octets, 72 on Ethernet. openPOWERLINK's MN takes a shorter
#: one for no answer (C_DLL_MINSIZE_STATUSRES = 72 with the Ethernet header) and resets the CN;
#: its own CN sends 72. The octets past the terminator are zero (decode reads them as padding).
STATUS_RESPONSE_MIN_LEN = 4 + _STATUS.size + 2 * _ERR_ENTRY.size
assert STATUS_RESPONSE_MIN_LEN == 58


class StatusResponse(NamedTuple):
    """ASnd StatusResponse: NMT state and error list, answer to SoA StatusRequest (§7.3.3.3)."""

    src: int
    dst: int = MN
    en: bool = False
    ec: bool = False
    pr: int = 0
    rs: int = 0
    nmt_status: int = 0
    static_error_bit_field: bytes = bytes(8)  # octet 0 = ERR_ErrorRegister_U8 (0x1001)
    error_entries: tuple[ErrorEntry, ...] = ()

    MESSAGE_TYPE = MessageType.ASND
    SERVICE_ID = ServiceId.STATUS_RESPONSE

    def encode_into(self, buf: bytearray | memoryview, offset: int = 0) -> int:
        if len(self.static_error_bit_field) != 8:
            raise ValueError("StatusResponse.static_error_bit_field must be 8 octets")
        if len(self.error_entries) > MAX_ERROR_ENTRIES:
            raise ValueError(f"StatusResponse: more than {MAX_ERROR_ENTRIES} error entries")
        _ASND.pack_into(buf, offset, 0x06, self.dst, self.src, 0x02)
        _STATUS.pack_into(buf, offset + 4, *_response_flags(self), self.static_error_bit_field)
        pos = offset + 4 + _STATUS.size
        for e in self.error_entries:
            if e.entry_type == 0:
                raise ValueError("StatusResponse: EntryType 0 is the list terminator")
            s, ns = divmod(e.time_stamp, 1_000_000_000)
            _ERR_ENTRY.pack_into(buf, pos, e.entry_type, e.error_code, s, ns,
                                 e.additional_information)
            pos += _ERR_ENTRY.size
        _ERR_ENTRY.pack_into(buf, pos, 0, 0, 0, 0, 0)  # terminator
        n = pos + _ERR_ENTRY.size - offset
        if n < STATUS_RESPONSE_MIN_LEN:  # room for one entry and the terminator, zeroed
            buf[offset + n:offset + STATUS_RESPONSE_MIN_LEN] = bytes(STATUS_RESPONSE_MIN_LEN - n)
            n = STATUS_RESPONSE_MIN_LEN
        return n

    @classmethod
    def _decode_service(cls, dst: int, src: int, body: bytes | memoryview) -> "StatusResponse":
        _check_len(body, _STATUS.size, "StatusResponse")
        f1, f2, stat, seb = _STATUS.unpack_from(body)
        entries = []
        pos = _STATUS.size
        # The list ends at a terminator (EntryType 0) or where the frame ends; a partial entry
        # at the end is Ethernet padding if its EntryType octets are zero, else truncation.
        while True:
            if pos + _ERR_ENTRY.size > len(body):
                if any(body[pos:pos + 2]):
                    raise DecodeError("StatusResponse.ErrorEntry", f"entry truncated: "
                                      f"{len(body) - pos} of {_ERR_ENTRY.size} octets")
                break
            etype, code, s, ns, add = _ERR_ENTRY.unpack_from(body, pos)
            if etype == 0:
                break
            if len(entries) == MAX_ERROR_ENTRIES:
                raise DecodeError("StatusResponse.ErrorEntry",
                                  f"more than {MAX_ERROR_ENTRIES} entries")
            if ns >= 1_000_000_000:
                raise DecodeError("StatusResponse.ErrorEntry.TimeStamp",
                                  f"nanoseconds {ns} not below 10^9")
            entries.append(ErrorEntry(etype, code, s * 1_000_000_000 + ns, add))
            pos += _ERR_ENTRY.size
        return cls(src, dst, *_response_header(f1, f2), stat, bytes(seb), tuple(entries))


_NMT_COMMANDS = frozenset(int(c) for c in NMTCommandId)


class NMTRequest(NamedTuple):
    """ASnd NMTRequest: a CN asks the MN to issue an NMT command (§7.3.6)."""

    src: int
    dst: int = MN
    requested_command_id: int = NMTCommandId.NMT_INVALID_SERVICE
    requested_command_target: int = 0
    requested_command_data: bytes = b""

    MESSAGE_TYPE = MessageType.ASND
    SERVICE_ID = ServiceId.NMT_REQUEST

    def encode_into(self, buf: bytearray | memoryview, offset: int = 0) -> int:
        n = len(self.requested_command_data)
        _ASND_NMT.pack_into(buf, offset, 0x06, self.dst, self.src, 0x03,
                            self.requested_command_id, self.requested_command_target)
        buf[offset + 6:offset + 6 + n] = self.requested_command_data
        return 6 + n

    @classmethod
    def _decode_service(cls, dst: int, src: int, body: bytes | memoryview) -> "NMTRequest":
        _check_len(body, 2, "NMTRequest")
        cid, target = body[0], body[1]
        if cid not in _NMT_COMMANDS:
            raise DecodeError("NMTRequest.NMTRequestedCommandID", f"unknown command 0x{cid:02X}")
        return cls(src, dst, NMTCommandId(cid), target, bytes(body[2:]))


# 0 MessageType | 1 Dst | 2 Src | 3 ServiceID | 4 CommandID | 5 target or rsvd
_ASND_NMT = struct.Struct("<BBBBBB")
#: length of the node list of the extended NMT commands: one bit per node ID 0..255
NODE_LIST_LEN = 32


class NMTCommand(NamedTuple):
    """ASnd NMTCommand: the MN changes the NMT state of one or all CNs (§7.3.1.2)."""

    dst: int
    src: int = MN
    command_id: int = NMTCommandId.NMT_INVALID_SERVICE
    command_data: bytes = b""  # node list for the *Ex commands, host name, date/time ...

    MESSAGE_TYPE = MessageType.ASND
    SERVICE_ID = ServiceId.NMT_COMMAND

    def encode_into(self, buf: bytearray | memoryview, offset: int = 0) -> int:
        n = len(self.command_data)
        _ASND_NMT.pack_into(buf, offset, 0x06, self.dst, self.src, 0x04, self.command_id, 0)
        buf[offset + 6:offset + 6 + n] = self.command_data
        return 6 + n

    @classmethod
    def _decode_service(cls, dst: int, src: int, body: bytes | memoryview) -> "NMTCommand":
        _check_len(body, 2, "NMTCommand")
        cid = body[0]
        if cid not in _NMT_COMMANDS:
            raise DecodeError("NMTCommand.NMTCommandId", f"unknown command 0x{cid:02X}")
        return cls(dst, src, NMTCommandId(cid), bytes(body[2:]))

    @property
    def node_list(self) -> frozenset[int]:
        """The node IDs addressed by an extended command (bit N of the 32-octet list)."""
        return node_list_from_bits(self.command_data[:NODE_LIST_LEN])


def node_list_to_bits(nodes: frozenset[int] | set[int] | list[int]) -> bytes:
    """Encode node IDs as the 256-bit node list of the extended NMT commands (§7.3.1.2.3)."""
    bits = bytearray(NODE_LIST_LEN)
    for n in nodes:
        if not 0 <= n <= 255:
            raise ValueError(f"node ID {n} out of range 0..255")
        bits[n >> 3] |= 1 << (n & 7)
    return bytes(bits)


def node_list_from_bits(bits: bytes) -> frozenset[int]:
    return frozenset(i * 8 + b for i, v in enumerate(bits) for b in range(8) if v >> b & 1)


# SDO over ASnd (§6.3.2): sequence layer
#   0 ReceiveSequenceNumber<<2 | ReceiveCon | 1 SendSequenceNumber<<2 | SendCon | 2 rsvd[2]
# command layer, from sequence-layer offset 4:
#   0 rsvd | 1 TransactionID | 2 flags Response Abort Segmentation | 3 CommandID
#   | 4 SegmentSize | 6 rsvd[2] | 8 [DataSize u32 on an initiate segment] | payload
_SDO_SEQ = struct.Struct("<BBxx")
_SDO_CMD = struct.Struct("<xBBBHxx")
_SDO_SIZE = struct.Struct("<I")
SDO_RESPONSE = 0x80  # epl.asnd.sdo.cmd.response
SDO_ABORT = 0x40  # epl.asnd.sdo.cmd.abort
_SDO_COMMANDS = frozenset(int(c) for c in SdoCommandId)


class SdoCommand(NamedTuple):
    """The SDO command layer of one segment (DS 301 §6.3.2.4)."""

    transaction_id: int
    command_id: int
    response: bool = False
    abort: bool = False
    segmentation: int = SdoSegmentation.EXPEDITED
    #: DataSize of the whole transfer; present on (and only on) an INITIATE segment
    data_size: int | None = None
    #: command payload of this segment: e.g. Index, SubIndex, rsvd, data for WriteByIndex;
    #: the abort code for an abort
    payload: bytes = b""

    @property
    def segment_size(self) -> int:
        """SegmentSize as sent: the octets after the 8-octet header, DataSize included."""
        return len(self.payload) + (4 if self.data_size is not None else 0)


class Sdo(NamedTuple):
    """ASnd SDO frame: sequence layer plus an optional command layer (DS 301 §6.3.2)."""

    dst: int
    src: int
    receive_sequence_number: int = 0  # 0..63
    receive_con: int = 0  # SdoCon
    send_sequence_number: int = 0  # 0..63
    send_con: int = 0  # SdoCon
    command: SdoCommand | None = None

    MESSAGE_TYPE = MessageType.ASND
    SERVICE_ID = ServiceId.SDO

    def encode_into(self, buf: bytearray | memoryview, offset: int = 0) -> int:
        for name in ("receive_sequence_number", "send_sequence_number"):
            if not 0 <= getattr(self, name) <= 63:
                raise ValueError(f"Sdo.{name} out of range 0..63")
        if not (0 <= self.receive_con <= 3 and 0 <= self.send_con <= 3):
            raise ValueError("Sdo connection codes out of range 0..3")
        _ASND.pack_into(buf, offset, 0x06, self.dst, self.src, 0x05)
        _SDO_SEQ.pack_into(buf, offset + 4, self.receive_sequence_number << 2 | self.receive_con,
                           self.send_sequence_number << 2 | self.send_con)
        c = self.command
        if c is None:
            return 8
        if (c.data_size is not None) != (c.segmentation == SdoSegmentation.INITIATE):
            raise ValueError("SdoCommand.data_size goes with (and only with) an INITIATE segment")
        flags = ((SDO_RESPONSE if c.response else 0) | (SDO_ABORT if c.abort else 0)
                 | (int(c.segmentation) & 3) << 4)
        _SDO_CMD.pack_into(buf, offset + 8, c.transaction_id, flags, c.command_id, c.segment_size)
        pos = offset + 16
        if c.data_size is not None:
            _SDO_SIZE.pack_into(buf, pos, c.data_size)
            pos += 4
        buf[pos:pos + len(c.payload)] = c.payload
        return pos + len(c.payload) - offset

    @classmethod
    def _decode_service(cls, dst: int, src: int, body: bytes | memoryview) -> "Sdo":
        _check_len(body, _SDO_SEQ.size, "Sdo.SequenceLayer")
        rs, ss = _SDO_SEQ.unpack_from(body)
        cmd = None
        if len(body) >= 4 + _SDO_CMD.size and (body[5] or body[6] & 0xF0 or body[7]
                                               or body[8] or body[9]):
            # a command header whose fields (TransactionID, flags, CommandID, SegmentSize) are
            # all zero is no command: a padded sequence-layer-only frame; reserved bits do not
            # count, or a frame would not re-encode to what it was decoded from
            tid, flags, cid, seg_size = _SDO_CMD.unpack_from(body, 4)
            if cid not in _SDO_COMMANDS:
                raise DecodeError("Sdo.CommandID", f"unknown SDO command 0x{cid:02X}")
            avail = len(body) - 12
            if seg_size > avail:
                raise DecodeError("Sdo.SegmentSize",
                                  f"{seg_size} exceeds the {avail} octets after the header")
            segmentation = SdoSegmentation((flags >> 4) & 3)
            data_size = None
            start = 12
            if segmentation == SdoSegmentation.INITIATE:
                if seg_size < 4:
                    raise DecodeError("Sdo.SegmentSize",
                                      f"{seg_size} leaves no room for the initiate's DataSize")
                (data_size,) = _SDO_SIZE.unpack_from(body, 12)
                start = 16
                if data_size < seg_size - 4:
                    raise DecodeError("Sdo.DataSize", f"{data_size} is less than the "
                                      f"{seg_size - 4} octets of this segment")
            cmd = SdoCommand(tid, SdoCommandId(cid), bool(flags & SDO_RESPONSE),
                             bool(flags & SDO_ABORT), segmentation, data_size,
                             bytes(body[start:12 + seg_size]))
        return cls(dst, src, rs >> 2, rs & 3, ss >> 2, ss & 3, cmd)


# --------------------------------------------------------------------------------------------
# Dispatch
# --------------------------------------------------------------------------------------------

AsndFrame = Union[IdentResponse, StatusResponse, NMTRequest, NMTCommand, Sdo]
Frame = Union[SoC, PReq, PRes, SoA, AsndFrame]
FRAME_TYPES: tuple[type, ...] = (SoC, PReq, PRes, SoA, IdentResponse, StatusResponse,
                                 NMTRequest, NMTCommand, Sdo)
_ASND_SERVICES = {int(c.SERVICE_ID): c for c in FRAME_TYPES if hasattr(c, "SERVICE_ID")}


def _decode_asnd(data: bytes | memoryview) -> AsndFrame:
    _check_len(data, 4, "ASnd")
    svid = data[3]
    cls = _ASND_SERVICES.get(svid)
    if cls is None:
        raise DecodeError("ASnd.ServiceID", f"unknown service 0x{svid:02X}")
    return cls._decode_service(data[1], data[2], memoryview(data)[4:])


_DECODERS = {
    MessageType.SOC: SoC._decode,
    MessageType.PREQ: PReq._decode,
    MessageType.PRES: PRes._decode,
    MessageType.SOA: SoA._decode,
    MessageType.ASND: _decode_asnd,
}


def decode(data: bytes | bytearray | memoryview, *, ethernet: bool = False) -> Frame:
    """Decode one POWERLINK frame.

    ``data`` starts at the MessageType octet (a POWERLINK/UDP datagram, or what follows the
    Ethernet header); with ``ethernet=True`` it is a whole Ethernet frame whose EtherType must
    be 0x88AB. Padding after the frame is ignored. Anything that is not a valid frame raises
    :class:`DecodeError` naming the field; no other exception leaves this function.
    """
    try:
        if ethernet:
            data = ethernet_payload(data)
        if len(data) < 3:
            raise DecodeError("MessageType", f"frame truncated: {len(data)} octets, need 3")
        decoder = _DECODERS.get(data[0] & 0x7F)
        if decoder is None:
            raise DecodeError("MessageType", f"0x{data[0] & 0x7F:02X} is not a POWERLINK "
                              "message type this stack handles")
        return decoder(data)
    except DecodeError:
        raise
    except Exception as exc:  # a codec bug must still surface as a DecodeError
        raise DecodeError("frame", f"{type(exc).__name__}: {exc}") from exc


def ethernet_payload(data: bytes | bytearray | memoryview) -> memoryview:
    """The POWERLINK part of an Ethernet frame; checks the EtherType."""
    if len(data) < ETH_HEADER_LEN:
        raise DecodeError("Ethernet", f"frame truncated: {len(data)} octets, need 14")
    ethertype = data[12] << 8 | data[13]
    if ethertype != ETHERTYPE_EPL:
        raise DecodeError("Ethernet.EtherType", f"0x{ethertype:04X} is not 0x88AB")
    return memoryview(data)[ETH_HEADER_LEN:]


def encode(frame: Frame) -> bytes:
    """The wire bytes of a frame (from MessageType on, without Ethernet padding)."""
    buf = bytearray(1500)
    try:
        n = frame.encode_into(buf, 0)
    except struct.error as exc:
        raise ValueError(f"{type(frame).__name__}: a field is out of range ({exc})") from exc
    return bytes(buf[:n])


#: the shortest POWERLINK frame on the wire: the 46-octet minimum Ethernet payload
MIN_FRAME_LEN = 46
_PAD = bytes(MIN_FRAME_LEN)


def encode_padded(frame: Frame) -> bytes:
    """The frame padded with zeros to :data:`MIN_FRAME_LEN`: what both transports send.

    Ethernet pads short frames anyway; a POWERLINK/UDP datagram must be padded the same way,
    because Wireshark reads fixed-size fields past a short frame's end (an NMTCommand or
    NMTRequest with no data octets is "malformed" to it). ``decode`` ignores the padding.
    """
    raw = encode(frame)
    return raw if len(raw) >= MIN_FRAME_LEN else raw + _PAD[len(raw):]


def _typed_eq(self: tuple, other: object) -> bool:
    return type(self) is type(other) and tuple.__eq__(self, other)


def _typed_ne(self: tuple, other: object) -> bool:
    return not _typed_eq(self, other)


def _frame_encode(self: Frame) -> bytes:
    return encode(self)


for _cls in FRAME_TYPES:
    # frames of different types never compare equal, even with equal field values
    _cls.__eq__ = _typed_eq  # type: ignore[method-assign, assignment]
    _cls.__ne__ = _typed_ne  # type: ignore[method-assign, assignment]
    _cls.__hash__ = tuple.__hash__  # type: ignore[method-assign, assignment]
    if "encode" not in vars(_cls):  # the cyclic frames have their own, faster one
        _cls.encode = _frame_encode  # type: ignore[attr-defined]
    if not hasattr(_cls, "SERVICE_ID"):
        _cls.SERVICE_ID = None  # type: ignore[attr-defined]
