"""Scapy layers for Ethernet POWERLINK V2 (EPSG DS 301 V1.x): the test oracle of the fast codec.

Importing this module binds POWERLINK to EtherType 0x88AB and to UDP port 3819 (both
directions), so ``sniff``/``rdpcap`` users get dissected frames::

    from scapy.all import rdpcap
    import epltools.scapy_layers  # noqa: F401
    rdpcap("cell.pcap")[0].show()

The layers are declared here from DS 301's frame tables, field by field, in scapy's own idiom,
and deliberately NOT derived from :mod:`epl.frames`: the tests compare the two, so a mistake
has to be made twice, independently, to go unnoticed. Scapy is far too slow for the cycle
(tens of µs per frame, see ``eplcell bench codec``); it is for tests, captures and users.

Layering (every field little-endian, as all POWERLINK data, DS 301 §4.6.1.1):

    EPL (MessageType, Destination, Source)
     ├─ EPLSoC / EPLPReq / EPLPRes / EPLSoA          by MessageType
     └─ EPLASnd (ServiceID)
         ├─ EPLIdentResponse / EPLStatusResponse / EPLNMTRequest / EPLNMTCommand
         └─ EPLSDOSequence ─ EPLSDOCommand           by ServiceID; command if present

Each frame ends where DS 301 says it ends (SoC and SoA with their reserved tail, 46 octets);
anything after it, such as the Ethernet padding to 60 octets, is dissected as ``Padding``.

The module's second half, :func:`from_frame` and :func:`to_values`, translates between a fast
path frame object and these layers by field name only (it reads attributes, never encodes).
"""
from __future__ import annotations

import socket
from typing import Any

from scapy.fields import (
    BitEnumField,
    BitField,
    ByteEnumField,
    ByteField,
    ConditionalField,
    FlagsField,
    IPField,
    LEFieldLenField,
    LEIntField,
    LELongField,
    LEShortField,
    PacketListField,
    StrField,
    StrFixedLenField,
    StrLenField,
    XByteField,
    XLEIntField,
    XLEShortField,
)
from scapy.layers.inet import UDP
from scapy.layers.l2 import Ether
from scapy.packet import Packet, Padding, Raw, bind_layers

ETHERTYPE_POWERLINK = 0x88AB
UDP_PORT_POWERLINK = 3819

# ---- code tables (DS 301), kept here as the oracle's own copy --------------------------------

#: DS 301 §4.6.1.1.1, MessageType
MESSAGE_TYPES = {0x01: "SoC", 0x03: "PReq", 0x04: "PRes", 0x05: "SoA", 0x06: "ASnd",
                 0x0D: "AInv"}
#: DS 301 §7.1.4, NMT state codes (CN names; the MN's share the values)
NMT_STATES = {0x00: "NMT_GS_OFF", 0x19: "NMT_GS_INITIALISING", 0x29: "NMT_GS_RESET_APPLICATION",
              0x39: "NMT_GS_RESET_COMMUNICATION", 0x79: "NMT_GS_RESET_CONFIGURATION",
              0x1C: "NMT_CS_NOT_ACTIVE", 0x1D: "NMT_CS_PRE_OPERATIONAL_1",
              0x5D: "NMT_CS_PRE_OPERATIONAL_2", 0x6D: "NMT_CS_READY_TO_OPERATE",
              0xFD: "NMT_CS_OPERATIONAL", 0x4D: "NMT_CS_STOPPED", 0x1E: "NMT_CS_BASIC_ETHERNET"}
#: DS 301 §4.6.1.1.5, SoA RequestedServiceID
REQUESTED_SERVICES = {0x00: "NoService", 0x01: "IdentRequest", 0x02: "StatusRequest",
                      0x03: "NMTRequestInvite", 0xFF: "UnspecifiedInvite"}
#: DS 301 §7.3.3.3, ASnd ServiceID
ASND_SERVICES = {0x01: "IdentResponse", 0x02: "StatusResponse", 0x03: "NMTRequest",
                 0x04: "NMTCommand", 0x05: "SDO"}
#: DS 301 §7.3.1.2, NMT command IDs
NMT_COMMANDS = {
    0x21: "NMTStartNode", 0x22: "NMTStopNode", 0x23: "NMTEnterPreOperational2",
    0x24: "NMTEnableReadyToOperate", 0x28: "NMTResetNode", 0x29: "NMTResetCommunication",
    0x2A: "NMTResetConfiguration", 0x2B: "NMTSwReset",
    0x41: "NMTStartNodeEx", 0x42: "NMTStopNodeEx", 0x43: "NMTEnterPreOperational2Ex",
    0x44: "NMTEnableReadyToOperateEx", 0x48: "NMTResetNodeEx",
    0x49: "NMTResetCommunicationEx", 0x4A: "NMTResetConfigurationEx", 0x4B: "NMTSwResetEx",
    0x62: "NMTNetHostNameSet", 0x63: "NMTFlushArpEntry",
    0x80: "NMTPublishConfiguredNodes", 0x90: "NMTPublishActiveNodes",
    0x91: "NMTPublishPreOperational1", 0x92: "NMTPublishPreOperational2",
    0x93: "NMTPublishReadyToOperate", 0x94: "NMTPublishOperational",
    0x95: "NMTPublishStopped", 0xA0: "NMTPublishEmergencyNew", 0xB0: "NMTPublishTime",
    0xFF: "NMTInvalidService"}
#: DS 301 §6.3.2.3, sequence layer connection codes (SendCon 3 is "valid, ack request")
SDO_CON = {0: "NoConnection", 1: "Initialization", 2: "ConnectionValid", 3: "ErrorOrAckRequest"}
#: DS 301 §6.3.2.4.1, command layer segmentation
SDO_SEGMENTATION = {0: "Expedited", 1: "Initiate", 2: "Segment", 3: "Complete"}
#: DS 301 §6.3.2.4.2, command layer CommandID
SDO_COMMANDS = {0x00: "NIL", 0x01: "WriteByIndex", 0x02: "ReadByIndex",
                0x03: "WriteAllByIndex", 0x04: "ReadAllByIndex", 0x05: "WriteByName",
                0x06: "ReadByName", 0x20: "FileWrite", 0x21: "FileRead",
                0x31: "WriteMultipleParameterByIndex", 0x32: "ReadMultipleParameterByIndex",
                0x70: "MaxSegmentSize"}
#: DS 301 §7.3.3.2.1, NMT_FeatureFlags_U32 bits 0..20 (bit 0 first)
FEATURE_FLAGS = ["Isochronous", "SDO_UDP", "SDO_ASnd", "SDO_PDO", "NMT_InfoServices",
                 "NMT_ExtNmtStateCmds", "PDO_Dynamic", "NMT_ServiceUdpIp", "CFM",
                 "DLL_MultiplexedAccess", "NMT_NodeIdBySW", "NMT_MNBasicEthernet",
                 "RT1", "RT2", "SDO_RW_All", "SDO_RW_Multiple", "Multiple_ASnd",
                 "Ring_Redundancy", "PResChaining", "Multiple_PReq_PRes", "DNA"] + [
                 f"reserved{i}" for i in range(21, 32)]

_DATA_SIZE_OCTETS = 4  # SDO initiate segment: DataSize (UNSIGNED32) before the data


class LEIPField(IPField):
    """An IP_ADDRESS carried as UNSIGNED32, hence little-endian on the wire (DS 301 §7.3.3.2.1,
    IdentResponse IPAddress / SubnetMask / DefaultGateway; Wireshark reads them so too)."""

    def i2m(self, pkt: Packet | None, x: Any) -> bytes:
        return super().i2m(pkt, x)[::-1]

    def m2i(self, pkt: Packet | None, x: bytes) -> str:
        return socket.inet_ntoa(x[::-1])


class _Tail(Packet):
    """A layer whose frame ends with its last field: the rest is padding, not a payload."""

    def extract_padding(self, s: bytes) -> tuple[bytes, bytes]:
        return b"", s


# ---- basic frame ------------------------------------------------------------------------------

class EPL(Packet):
    """POWERLINK basic frame, octets 0..2 of every frame (DS 301 §4.6.1.1, Table "POWERLINK
    basic frame"): MessageType in bits 0..6 of octet 0 (bit 7 reserved), then the destination
    and source node IDs."""

    name = "POWERLINK"
    fields_desc = [
        BitField("reserved", 0, 1),
        BitEnumField("mtyp", 0x01, 7, MESSAGE_TYPES),
        ByteField("dst", 0xFF),
        ByteField("src", 0xF0),
    ]

    def guess_payload_class(self, payload: bytes) -> type[Packet]:
        return _BY_MESSAGE_TYPE.get(self.mtyp, Raw)


class EPLSoC(_Tail):
    """Start of Cycle (DS 301 §4.6.1.1.2): octet 3 reserved, 4 flags MC (bit 7) PS (bit 6),
    5 reserved, 6 NetTime (seconds, nanoseconds), 14 RelativeTime (µs, UNSIGNED64), 22..45
    reserved: 46 octets."""

    name = "POWERLINK SoC"
    fields_desc = [
        XByteField("reserved1", 0),
        BitField("mc", 0, 1),
        BitField("ps", 0, 1),
        BitField("reserved2", 0, 6),
        XByteField("reserved3", 0),
        LEIntField("net_time_seconds", 0),
        LEIntField("net_time_nanoseconds", 0),
        LELongField("relative_time", 0),
        StrFixedLenField("reserved4", bytes(24), 24),
    ]


class EPLPReq(_Tail):
    """Poll Request (DS 301 §4.6.1.1.3): octet 4 flags MS (bit 5) EA (bit 2) RD (bit 0),
    6 PDOVersion, 8 Size, 10 the RPDO payload of Size octets."""

    name = "POWERLINK PReq"
    fields_desc = [
        XByteField("reserved1", 0),
        BitField("reserved2", 0, 2),
        BitField("ms", 0, 1),
        BitField("reserved3", 0, 2),
        BitField("ea", 0, 1),
        BitField("reserved4", 0, 1),
        BitField("rd", 0, 1),
        XByteField("reserved5", 0),
        XByteField("pdo_version", 0),
        XByteField("reserved6", 0),
        LEFieldLenField("size", None, length_of="data"),
        StrLenField("data", b"", length_from=lambda pkt: pkt.size),
    ]


class EPLPRes(_Tail):
    """Poll Response (DS 301 §4.6.1.1.4): octet 3 NMTStatus, 4 flags MS (bit 5) EN (bit 4)
    RD (bit 0), 5 PR (bits 3..5) RS (bits 0..2), 6 PDOVersion, 8 Size, 10 the TPDO payload."""

    name = "POWERLINK PRes"
    fields_desc = [
        ByteEnumField("nmt_status", 0, NMT_STATES),
        BitField("reserved1", 0, 2),
        BitField("ms", 0, 1),
        BitField("en", 0, 1),
        BitField("reserved2", 0, 3),
        BitField("rd", 0, 1),
        BitField("reserved3", 0, 2),
        BitField("pr", 0, 3),
        BitField("rs", 0, 3),
        XByteField("pdo_version", 0),
        XByteField("reserved4", 0),
        LEFieldLenField("size", None, length_of="data"),
        StrLenField("data", b"", length_from=lambda pkt: pkt.size),
    ]


class EPLSoA(_Tail):
    """Start of Asynchronous (DS 301 §4.6.1.1.5): octet 3 NMTStatus, 4 flags EA (bit 2)
    ER (bit 1), 6 RequestedServiceID, 7 RequestedServiceTarget, 8 EPLVersion, 9..45 reserved:
    46 octets."""

    name = "POWERLINK SoA"
    fields_desc = [
        ByteEnumField("nmt_status", 0, NMT_STATES),
        BitField("reserved1", 0, 5),
        BitField("ea", 0, 1),
        BitField("er", 0, 1),
        BitField("reserved2", 0, 1),
        XByteField("reserved3", 0),
        ByteEnumField("requested_service_id", 0, REQUESTED_SERVICES),
        ByteField("requested_service_target", 0),
        XByteField("epl_version", 0x20),
        StrFixedLenField("reserved4", bytes(37), 37),
    ]


class EPLASnd(Packet):
    """Asynchronous Send (DS 301 §4.6.1.1.6): octet 3 ServiceID, then the service's data."""

    name = "POWERLINK ASnd"
    fields_desc = [ByteEnumField("svid", 0x05, ASND_SERVICES)]

    def guess_payload_class(self, payload: bytes) -> type[Packet]:
        return _BY_SERVICE_ID.get(self.svid, Raw)


# ---- ASnd services ----------------------------------------------------------------------------

def _en_ec_pr_rs() -> list:
    """The two flag octets that open IdentResponse and StatusResponse: EN (bit 4) EC (bit 3),
    then PR (bits 3..5) RS (bits 0..2), as in PRes (DS 301 §7.3.3.2.1, §7.3.3.3.1)."""
    return [
        BitField("reserved1", 0, 3),
        BitField("en", 0, 1),
        BitField("ec", 0, 1),
        BitField("reserved2", 0, 3),
        BitField("reserved3", 0, 2),
        BitField("pr", 0, 3),
        BitField("rs", 0, 3),
        ByteEnumField("nmt_status", 0, NMT_STATES),
    ]


class EPLIdentResponse(_Tail):
    """IdentResponse (DS 301 §7.3.3.2.1), offsets from the ServiceID's successor: 0 EN EC,
    1 PR RS, 2 NMTStatus, 4 EPLVersion, 6 FeatureFlags, 10 MTU, 12 PollInSize,
    14 PollOutSize, 16 ResponseTime, 22 DeviceType, 26 VendorId, 30 ProductCode,
    34 RevisionNumber, 38 SerialNumber, 42 VendorSpecificExtension1 (8), 50..62 the
    configuration and application date/time, 66 IPAddress, 70 SubnetMask, 74 DefaultGateway,
    78 HostName (32), 110 VendorSpecificExtension2 (48): 158 octets."""

    name = "POWERLINK IdentResponse"
    fields_desc = _en_ec_pr_rs() + [
        XByteField("reserved4", 0),
        XByteField("epl_version", 0x20),
        XByteField("reserved5", 0),
        FlagsField("feature_flags", 0, -32, FEATURE_FLAGS),
        LEShortField("mtu", 300),
        LEShortField("poll_in_size", 0),
        LEShortField("poll_out_size", 0),
        LEIntField("response_time", 0),
        XLEShortField("reserved6", 0),
        XLEIntField("device_type", 0),
        XLEIntField("vendor_id", 0),
        XLEIntField("product_code", 0),
        XLEIntField("revision_number", 0),
        XLEIntField("serial_number", 0),
        LELongField("vendor_specific_ext1", 0),
        LEIntField("verify_configuration_date", 0),
        LEIntField("verify_configuration_time", 0),
        LEIntField("application_sw_date", 0),
        LEIntField("application_sw_time", 0),
        LEIPField("ip_address", "0.0.0.0"),
        LEIPField("subnet_mask", "0.0.0.0"),
        LEIPField("default_gateway", "0.0.0.0"),
        StrFixedLenField("host_name", b"", 32),
        StrFixedLenField("vendor_specific_ext2", bytes(48), 48),
    ]


class EPLErrorEntry(_Tail):
    """One error/event entry (DS 301 §6.5.8.1, ERR_History_ADOM): EntryType (bit 15
    manufacturer-specific, bit 14 status/history, bits 12..13 mode, bits 0..11 profile),
    ErrorCode, TimeStamp (NETTIME seconds, nanoseconds), AdditionalInformation: 20 octets."""

    name = "POWERLINK ErrorEntry"
    fields_desc = [
        BitField("bit15", 0, 1, tot_size=-2),
        BitField("bit14", 0, 1),
        BitField("mode", 0, 2),
        BitField("profile", 0, 12, end_tot_size=-2),
        XLEShortField("error_code", 0),
        LEIntField("time_stamp_seconds", 0),
        LEIntField("time_stamp_nanoseconds", 0),
        LELongField("additional_information", 0),
    ]


def _next_error_entry(pkt: Packet, done: list, cur: Packet | None,
                      remain: bytes) -> type[Packet] | None:
    # the list ends at an entry whose EntryType is 0 (left for the terminator) or with the frame
    if len(remain) >= 20 and remain[:2] != b"\0\0":
        return EPLErrorEntry
    return None


class EPLStatusResponse(_Tail):
    """StatusResponse (DS 301 §7.3.3.3.1): 0 EN EC, 1 PR RS, 2 NMTStatus, 3..5 reserved,
    6 StaticErrorBitField (8; octet 0 is ERR_ErrorRegister_U8), 14 the error entries, closed by
    a 20-octet entry of EntryType 0."""

    name = "POWERLINK StatusResponse"
    fields_desc = _en_ec_pr_rs() + [
        StrFixedLenField("reserved4", bytes(3), 3),
        StrFixedLenField("static_error_bit_field", bytes(8), 8),
        PacketListField("error_entries", [], EPLErrorEntry, next_cls_cb=_next_error_entry),
        StrFixedLenField("terminator", bytes(20), 20),
        # the frame is sent with room for two entries at least (58 octets: openPOWERLINK's
        # C_DLL_MINSIZE_STATUSRES), so a list with no entry carries a zeroed one after the end
        ConditionalField(StrFixedLenField("reserved_fill", bytes(20), 20),
                         lambda p: not p.error_entries),
    ]


class EPLNMTRequest(_Tail):
    """NMTRequest (DS 301 §7.3.6.1): 0 NMTRequestedCommandID, 1 NMTRequestedCommandTarget,
    2 NMTRequestedCommandData (to the end of the frame: padding included, DS 301 gives it no
    length)."""

    name = "POWERLINK NMTRequest"
    fields_desc = [
        ByteEnumField("requested_command_id", 0xFF, NMT_COMMANDS),
        ByteField("requested_command_target", 0),
        StrField("requested_command_data", b""),
    ]


class EPLNMTCommand(_Tail):
    """NMTCommand (DS 301 §7.3.1.2): 0 NMTCommandID, 1 reserved, 2 NMTCommandData (node list of
    the extended commands, host name, time ...; to the end of the frame)."""

    name = "POWERLINK NMTCommand"
    fields_desc = [
        ByteEnumField("command_id", 0xFF, NMT_COMMANDS),
        XByteField("reserved1", 0),
        StrField("command_data", b""),
    ]


class EPLSDOSequence(Packet):
    """SDO sequence layer (DS 301 §6.3.2.3): ReceiveSequenceNumber (bits 2..7) ReceiveCon
    (bits 0..1), SendSequenceNumber SendCon, 2 reserved octets."""

    name = "POWERLINK SDO sequence layer"
    fields_desc = [
        BitField("receive_sequence_number", 0, 6),
        BitEnumField("receive_con", 0, 2, SDO_CON),
        BitField("send_sequence_number", 0, 6),
        BitEnumField("send_con", 0, 2, SDO_CON),
        XLEShortField("reserved1", 0),
    ]

    def guess_payload_class(self, payload: bytes) -> type[Packet]:
        # A frame without command layer (an acknowledge, a connection set-up) is padded with
        # zeros: a command header whose fields (TransactionID, flags, CommandID, SegmentSize;
        # not its reserved bits) are all zero is read as "no command".
        if len(payload) >= 8 and (payload[1] or payload[2] & 0xF0 or any(payload[3:6])):
            return EPLSDOCommand
        return Padding


def _is_initiate(pkt: Packet) -> bool:
    return pkt.segmentation == 1


class EPLSDOCommand(_Tail):
    """SDO command layer (DS 301 §6.3.2.4): 0 reserved, 1 TransactionID, 2 Response (bit 7)
    Abort (bit 6) Segmentation (bits 4..5), 3 CommandID, 4 SegmentSize, 6 reserved; then, on an
    initiate segment only, DataSize (UNSIGNED32); then the segment's data. SegmentSize counts
    every octet after the 8-octet header, DataSize included (what Wireshark reassembles)."""

    name = "POWERLINK SDO command layer"
    fields_desc = [
        XByteField("reserved1", 0),
        ByteField("transaction_id", 0),
        BitField("response", 0, 1),
        BitField("abort", 0, 1),
        BitEnumField("segmentation", 0, 2, SDO_SEGMENTATION),
        BitField("reserved2", 0, 4),
        ByteEnumField("command_id", 0, SDO_COMMANDS),
        LEFieldLenField("segment_size", None, length_of="data",
                        adjust=lambda pkt, n: n + (_DATA_SIZE_OCTETS if _is_initiate(pkt) else 0)),
        XLEShortField("reserved3", 0),
        ConditionalField(LEIntField("data_size", 0), _is_initiate),
        StrLenField("data", b"", length_from=lambda pkt: max(
            0, pkt.segment_size - (_DATA_SIZE_OCTETS if _is_initiate(pkt) else 0))),
    ]


_BY_MESSAGE_TYPE: dict[int, type[Packet]] = {0x01: EPLSoC, 0x03: EPLPReq, 0x04: EPLPRes,
                                             0x05: EPLSoA, 0x06: EPLASnd}
_BY_SERVICE_ID: dict[int, type[Packet]] = {0x01: EPLIdentResponse, 0x02: EPLStatusResponse,
                                           0x03: EPLNMTRequest, 0x04: EPLNMTCommand,
                                           0x05: EPLSDOSequence}

# Building: stacking a layer fills in the dispatching field (EPL()/EPLSoC() has mtyp 1).
# Dissecting goes through the guess_payload_class tables above.
for _mtyp, _cls in _BY_MESSAGE_TYPE.items():
    bind_layers(EPL, _cls, mtyp=_mtyp)
for _svid, _cls in _BY_SERVICE_ID.items():
    bind_layers(EPLASnd, _cls, svid=_svid)
bind_layers(EPLSDOSequence, EPLSDOCommand)
bind_layers(Ether, EPL, type=ETHERTYPE_POWERLINK)
bind_layers(UDP, EPL, dport=UDP_PORT_POWERLINK)
bind_layers(UDP, EPL, sport=UDP_PORT_POWERLINK)


# ---- bridge to the fast path's frame objects --------------------------------------------------
# By field name only: the fast path's encoder is never called here.

_NS = 1_000_000_000


def from_frame(frame: Any) -> Packet:
    """The scapy packet (from the EPL layer on) with the field values of a fast path frame."""
    kind = type(frame).__name__
    v = frame._asdict()
    if kind in ("SoC", "PReq", "PRes", "SoA"):
        head = EPL(dst=v.pop("dst"), src=v.pop("src"))
        if kind == "SoC":
            s, ns = divmod(v.pop("net_time"), _NS)
            return head / EPLSoC(net_time_seconds=s, net_time_nanoseconds=ns, **_ints(v))
        if kind in ("PReq", "PRes"):
            data = v.pop("payload")
            return head / _BY_NAME[kind](data=data, **_ints(v))
        return head / EPLSoA(**_ints(v))
    head = EPL(dst=v.pop("dst"), src=v.pop("src")) / EPLASnd()
    if kind == "IdentResponse":
        v["host_name"] = v["host_name"].encode("latin-1")
        return head / EPLIdentResponse(**_ints(v))
    if kind == "StatusResponse":
        entries = [_error_entry(e) for e in v.pop("error_entries")]
        return head / EPLStatusResponse(error_entries=entries, **_ints(v))
    if kind == "NMTRequest":
        return head / EPLNMTRequest(**_ints(v))
    if kind == "NMTCommand":
        return head / EPLNMTCommand(**_ints(v))
    if kind == "Sdo":
        cmd = v.pop("command")
        seq = head / EPLSDOSequence(**_ints(v))
        if cmd is None:
            return seq
        c = cmd._asdict()
        data_size = c.pop("data_size")
        if data_size is not None:
            c["data_size"] = data_size
        c["data"] = c.pop("payload")
        return seq / EPLSDOCommand(**_ints(c))
    raise TypeError(f"no scapy layer for {kind}")


def to_values(pkt: Packet) -> tuple[str, dict[str, Any]]:
    """The frame type name and field values (in the fast path's vocabulary) of a dissected
    packet; the inverse of :func:`from_frame`."""
    epl = pkt[EPL]
    head = {"dst": epl.dst, "src": epl.src}
    body = epl.payload
    if isinstance(body, EPLASnd):
        body = body.payload
    kind = _NAME_OF.get(type(body))
    if kind is None:
        raise ValueError(f"not a POWERLINK frame this bridge knows: {pkt.summary()}")
    v = {f.name: body.getfieldval(f.name) for f in body.fields_desc
         if not f.name.startswith("reserved") and f.name not in ("size", "terminator")}
    v.update(head)
    if kind == "SoC":
        v["net_time"] = v.pop("net_time_seconds") * _NS + v.pop("net_time_nanoseconds")
    if kind in ("PReq", "PRes"):
        v["payload"] = v.pop("data")
    if kind == "IdentResponse":
        v["feature_flags"] = int(v["feature_flags"])
        v["host_name"] = v["host_name"].rstrip(b"\0").decode("latin-1")
    if kind == "StatusResponse":
        v["error_entries"] = tuple(_entry_values(e) for e in v["error_entries"])
    if kind == "Sdo":
        cmd = body.payload
        if isinstance(cmd, EPLSDOCommand):
            c = {f.name: cmd.getfieldval(f.name) for f in cmd.fields_desc
                 if not f.name.startswith("reserved") and f.name != "segment_size"}
            c["data_size"] = c["data_size"] if cmd.segmentation == 1 else None
            c["payload"] = c.pop("data")
            v["command"] = c
        else:
            v["command"] = None
    for flag in ("mc", "ps", "ms", "ea", "rd", "en", "er", "ec"):
        if flag in v:
            v[flag] = bool(v[flag])
    if isinstance(v.get("command"), dict):
        v["command"]["response"] = bool(v["command"]["response"])
        v["command"]["abort"] = bool(v["command"]["abort"])
    return kind, v


def _ints(values: dict[str, Any]) -> dict[str, Any]:
    # IntEnum members and bools as plain ints: what scapy fields expect
    return {k: (int(x) if isinstance(x, int) else x) for k, x in values.items()}


def _error_entry(e: Any) -> EPLErrorEntry:
    s, ns = divmod(e.time_stamp, _NS)
    t = e.entry_type
    return EPLErrorEntry(bit15=t >> 15 & 1, bit14=t >> 14 & 1, mode=t >> 12 & 3,
                         profile=t & 0xFFF, error_code=e.error_code, time_stamp_seconds=s,
                         time_stamp_nanoseconds=ns,
                         additional_information=e.additional_information)


def _entry_values(e: EPLErrorEntry) -> dict[str, int]:
    return {"entry_type": e.bit15 << 15 | e.bit14 << 14 | e.mode << 12 | e.profile,
            "error_code": e.error_code,
            "time_stamp": e.time_stamp_seconds * _NS + e.time_stamp_nanoseconds,
            "additional_information": e.additional_information}


_BY_NAME: dict[str, type[Packet]] = {"PReq": EPLPReq, "PRes": EPLPRes}
_NAME_OF: dict[type[Packet], str] = {
    EPLSoC: "SoC", EPLPReq: "PReq", EPLPRes: "PRes", EPLSoA: "SoA",
    EPLIdentResponse: "IdentResponse", EPLStatusResponse: "StatusResponse",
    EPLNMTRequest: "NMTRequest", EPLNMTCommand: "NMTCommand", EPLSDOSequence: "Sdo",
}
