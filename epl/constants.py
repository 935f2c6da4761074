"""Codes and addresses of Ethernet POWERLINK, as EPSG DS 301 (V1.x) defines them.

Names follow the standard so that a reader of the specification, of openPOWERLINK or of
Wireshark's `epl` dissector finds the same words here.
"""
from __future__ import annotations

from enum import IntEnum

#: EtherType of POWERLINK V2 frames (DS 301 §4.6.1.1)
ETHERTYPE_EPL = 0x88AB
#: UDP port of POWERLINK/UDP (DS 301 §5.1.2; Wireshark decodes it as EPL)
UDP_PORT_EPL = 3819
#: smallest Ethernet frame without FCS; shorter frames are padded (IEEE 802.3)
ETH_MIN_FRAME = 60
ETH_HEADER_LEN = 14
#: largest POWERLINK payload in one Ethernet frame (1500 minus the 3-octet basic header)
EPL_MAX_PAYLOAD = 1497
#: largest isochronous PDO payload (C_DLL_ISOCHR_MAX_PAYL, DS 301 Appendix 3.1)
C_DLL_ISOCHR_MAX_PAYL = 1490
#: largest ASnd payload (C_DLL_MAX_ASYNC_MTU - 4 header octets)
C_DLL_MAX_ASND_PAYL = 1496 - 4

#: multicast destination MACs of the cyclic frames (DS 301 §4.6.1.1, C_DLL_MULTICAST_*)
MAC_SOC = bytes.fromhex("01111e000001")
MAC_PRES = bytes.fromhex("01111e000002")
MAC_SOA = bytes.fromhex("01111e000003")
MAC_ASND = bytes.fromhex("01111e000004")
MAC_BROADCAST = b"\xff" * 6


class NodeId(IntEnum):
    """Special POWERLINK node IDs (DS 301 §4.2.1.1)."""

    INVALID = 0x00
    MN_DEFAULT = 0xF0  # 240, C_ADR_MN_DEF_NODE_ID
    DIAGNOSTIC = 0xFD  # 253, C_ADR_DIAG_DEF_NODE_ID
    ROUTER = 0xFE  # 254, C_ADR_RT1_DEF_NODE_ID
    BROADCAST = 0xFF  # 255, C_ADR_BROADCAST


#: the cell's nodes (docs/DESIGN.md, "Hosts and links")
NODE_MN = 240
NODE_CAMERA = 1
NODE_DRIVE = 2
NODE_IO = 3


class MessageType(IntEnum):
    """MessageType field, octet 0 bits 0..6 (DS 301 §4.6.1.1.1)."""

    SOC = 0x01
    PREQ = 0x03
    PRES = 0x04
    SOA = 0x05
    ASND = 0x06
    AINV = 0x0D  # ring redundancy (DS 302-A); recognised, not used by the cell


class NMTState(IntEnum):
    """NMT state codes (DS 301 §7.1.4, Table 98 NMT_StateValues).

    CN (NMT_CS_*) and MN (NMT_MS_*) states share codes; the names here are the CN's, the MN's
    have the same values.
    """

    NMT_GS_OFF = 0x00
    NMT_GS_INITIALISING = 0x19
    NMT_GS_RESET_APPLICATION = 0x29
    NMT_GS_RESET_COMMUNICATION = 0x39
    NMT_GS_RESET_CONFIGURATION = 0x79
    NOT_ACTIVE = 0x1C
    PRE_OPERATIONAL_1 = 0x1D
    PRE_OPERATIONAL_2 = 0x5D
    READY_TO_OPERATE = 0x6D
    OPERATIONAL = 0xFD
    STOPPED = 0x4D
    BASIC_ETHERNET = 0x1E


class ServiceId(IntEnum):
    """ASnd ServiceID (DS 301 §7.3.3.3, Table 108)."""

    IDENT_RESPONSE = 0x01
    STATUS_RESPONSE = 0x02
    NMT_REQUEST = 0x03
    NMT_COMMAND = 0x04
    SDO = 0x05


class RequestedServiceId(IntEnum):
    """SoA RequestedServiceID (DS 301 §4.6.1.1.5, Table 29)."""

    NO_SERVICE = 0x00
    IDENT_REQUEST = 0x01
    STATUS_REQUEST = 0x02
    NMT_REQUEST_INVITE = 0x03
    UNSPECIFIED_INVITE = 0xFF


class NMTCommandId(IntEnum):
    """NMT command IDs (DS 301 §7.3.1.2, Tables 104-106)."""

    # plain state commands
    NMT_START_NODE = 0x21
    NMT_STOP_NODE = 0x22
    NMT_ENTER_PRE_OPERATIONAL_2 = 0x23
    NMT_ENABLE_READY_TO_OPERATE = 0x24
    NMT_RESET_NODE = 0x28
    NMT_RESET_COMMUNICATION = 0x29
    NMT_RESET_CONFIGURATION = 0x2A
    NMT_SW_RESET = 0x2B
    # extended state commands: NMTCommandData carries a node list (256-bit field)
    NMT_START_NODE_EX = 0x41
    NMT_STOP_NODE_EX = 0x42
    NMT_ENTER_PRE_OPERATIONAL_2_EX = 0x43
    NMT_ENABLE_READY_TO_OPERATE_EX = 0x44
    NMT_RESET_NODE_EX = 0x48
    NMT_RESET_COMMUNICATION_EX = 0x49
    NMT_RESET_CONFIGURATION_EX = 0x4A
    NMT_SW_RESET_EX = 0x4B
    # managing commands
    NMT_NET_HOST_NAME_SET = 0x62
    NMT_FLUSH_ARP_ENTRY = 0x63
    # info services
    NMT_PUBLISH_CONFIGURED_NODES = 0x80
    NMT_PUBLISH_ACTIVE_NODES = 0x90
    NMT_PUBLISH_PRE_OPERATIONAL_1 = 0x91
    NMT_PUBLISH_PRE_OPERATIONAL_2 = 0x92
    NMT_PUBLISH_READY_TO_OPERATE = 0x93
    NMT_PUBLISH_OPERATIONAL = 0x94
    NMT_PUBLISH_STOPPED = 0x95
    NMT_PUBLISH_EMERGENCY_NEW = 0xA0
    NMT_PUBLISH_TIME = 0xB0
    NMT_INVALID_SERVICE = 0xFF

    @property
    def is_extended(self) -> bool:
        """True for commands whose data is a node list bit field."""
        return 0x40 <= self.value <= 0x4F


#: plain state command -> its extended (node list) twin
EXTENDED_OF = {
    NMTCommandId.NMT_START_NODE: NMTCommandId.NMT_START_NODE_EX,
    NMTCommandId.NMT_STOP_NODE: NMTCommandId.NMT_STOP_NODE_EX,
    NMTCommandId.NMT_ENTER_PRE_OPERATIONAL_2: NMTCommandId.NMT_ENTER_PRE_OPERATIONAL_2_EX,
    NMTCommandId.NMT_ENABLE_READY_TO_OPERATE: NMTCommandId.NMT_ENABLE_READY_TO_OPERATE_EX,
    NMTCommandId.NMT_RESET_NODE: NMTCommandId.NMT_RESET_NODE_EX,
    NMTCommandId.NMT_RESET_COMMUNICATION: NMTCommandId.NMT_RESET_COMMUNICATION_EX,
    NMTCommandId.NMT_RESET_CONFIGURATION: NMTCommandId.NMT_RESET_CONFIGURATION_EX,
    NMTCommandId.NMT_SW_RESET: NMTCommandId.NMT_SW_RESET_EX,
}


class SdoCon(IntEnum):
    """SDO sequence layer connection codes, ReceiveCon / SendCon (DS 301 §6.3.2.3, Table 50)."""

    NO_CONNECTION = 0
    INITIALIZATION = 1
    CONNECTION_VALID = 2
    #: as ReceiveCon: error response (retransmission request)
    ERROR_RESPONSE = 3
    #: as SendCon: connection valid with acknowledge request
    ACK_REQUEST = 3


class SdoSegmentation(IntEnum):
    """SDO command layer segmentation field (DS 301 §6.3.2.4.1, Table 54)."""

    EXPEDITED = 0
    INITIATE = 1
    SEGMENT = 2
    COMPLETE = 3


class SdoCommandId(IntEnum):
    """SDO command layer CommandID (DS 301 §6.3.2.4.2)."""

    NIL = 0x00
    WRITE_BY_INDEX = 0x01
    READ_BY_INDEX = 0x02
    WRITE_ALL_BY_INDEX = 0x03
    READ_ALL_BY_INDEX = 0x04
    WRITE_BY_NAME = 0x05
    READ_BY_NAME = 0x06
    FILE_WRITE = 0x20
    FILE_READ = 0x21
    WRITE_MULTIPLE_PARAMETER_BY_INDEX = 0x31
    READ_MULTIPLE_PARAMETER_BY_INDEX = 0x32
    MAX_SEGMENT_SIZE = 0x70


class SdoAbortCode(IntEnum):
    """SDO abort codes (DS 301 §6.3.2.4.2.2, Table 58; shared with CiA 301)."""

    PROTOCOL_TIMED_OUT = 0x05040000
    COMMAND_INVALID = 0x05040001
    INVALID_BLOCK_SIZE = 0x05040002
    INVALID_SEQUENCE_NUMBER = 0x05040003
    OUT_OF_MEMORY = 0x05040005
    UNSUPPORTED_ACCESS = 0x06010000
    WRITE_ONLY = 0x06010001
    READ_ONLY = 0x06010002
    OBJECT_DOES_NOT_EXIST = 0x06020000
    OBJECT_NOT_MAPPABLE = 0x06040041
    PDO_LENGTH_EXCEEDED = 0x06040042
    GENERAL_PARAMETER_INCOMPATIBILITY = 0x06040043
    INVALID_HEARTBEAT = 0x06040044
    GENERAL_INTERNAL_INCOMPATIBILITY = 0x06040047
    HARDWARE_ERROR = 0x06060000
    TYPE_LENGTH_MISMATCH = 0x06070010
    TYPE_LENGTH_TOO_HIGH = 0x06070012
    TYPE_LENGTH_TOO_LOW = 0x06070013
    SUBINDEX_DOES_NOT_EXIST = 0x06090011
    VALUE_RANGE_EXCEEDED = 0x06090030
    VALUE_TOO_HIGH = 0x06090031
    VALUE_TOO_LOW = 0x06090032
    MAX_LESS_THAN_MIN = 0x06090036
    GENERAL_ERROR = 0x08000000
    DATA_TRANSFER = 0x08000020
    DATA_TRANSFER_LOCAL_CONTROL = 0x08000021
    DATA_TRANSFER_DEVICE_STATE = 0x08000022
    OBJECT_DICTIONARY_NOT_PRESENT = 0x08000023
    CONFIG_DATA_EMPTY = 0x08000024


class ErrorEntryType(IntEnum):
    """StatusResponse error entry mode bits (DS 301 §6.5.8.1, EntryType bits 12..13)."""

    NOT_IN_HISTORY = 0  # reserved
    OCCURRED = 1  # status entry / error occurred
    CLEARED = 2
    ONE_SHOT = 3


def node_name(node_id: int) -> str:
    """A short name for a node ID as Wireshark shows it."""
    if node_id == NodeId.MN_DEFAULT:
        return "MN"
    if node_id == NodeId.BROADCAST:
        return "broadcast"
    return f"CN {node_id}"
