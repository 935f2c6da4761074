"""The communication objects of the cell's nodes (DS 301 §7.2, communication profile area).

:func:`cn_communication` and :func:`mn_communication` return the entry declarations (data,
see :mod:`epl.od`) of the 0x1000..0x1FFF objects a CN and the MN use; :data:`NODE_PROFILES`
names every node of the cell (``mn``, ``camera``, ``drive``, ``io``) with its identity, and
appliances extend a profile with their application objects (0x2000+)::

    NODE_PROFILES["camera"] = NODE_PROFILES["camera"].extended(ldsi_entries)
    od = node_profile("camera").object_dictionary()

Names, codes and defaults are DS 301's (checked against openPOWERLINK's XDD files and
Wireshark's object name table). Where the cell departs from the standard's default the
constant below says why.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntFlag
from typing import Iterable, Sequence

from epl.constants import (
    C_DLL_ISOCHR_MAX_PAYL,
    NODE_CAMERA,
    NODE_DRIVE,
    NODE_IO,
    NODE_MN,
    NMTState,
)
from epl.od import Access, DataType, Entry, ObjectDictionary, Var, array, record, var

T = DataType
RO, RW, CONST = Access.RO, Access.RW, Access.CONST

#: NMT_CycleLen_U32 of the emulated cell, µs (docs/DESIGN.md, "Timing")
CYCLE_LEN_US = 1000
#: Threshold_U32 of the loss counters. DS 301's default 15 drops a node after the second
#: consecutive loss (+8 each); the cell uses 96 (12 losses) so that a 5-10 ms stall of these
#: shared hosts is survived while a dead node is still noticed within ~12 cycles.
CELL_LOSS_THRESHOLD = 96
#: DS 301 default of the Threshold_U32 entries, for a standard-conformant configuration
DS301_LOSS_THRESHOLD = 15
#: NMT_MNCNPResTimeout_AU32 of the cell, ns: a Python CN answers in ~50-200 µs
#: (docs/DESIGN.md, "Timing")
CELL_PRES_TIMEOUT_NS = 400_000
#: DLL_LossOfFrameTolerance_U32 (ns): DS 301 default
LOSS_OF_FRAME_TOLERANCE_NS = 100_000
#: PReqActPayloadLimit_U16 / PResActPayloadLimit_U16: the DS 301 minimum and default
PAYLOAD_LIMIT = 36
#: entries of each PDO mapping object (DS 301 allows up to 254; 32 is plenty for the cell)
MAPPING_ENTRIES = 32
#: number of sub-entries of the per-node arrays (node IDs 1..254)
NODES = 254


class FeatureFlag(IntFlag):
    """NMT_FeatureFlags_U32 bits (DS 301 §7.2.1.1.4, 0x1F82)."""

    ISOCHRONOUS = 1 << 0
    SDO_BY_UDP_IP = 1 << 1
    SDO_BY_ASND = 1 << 2
    SDO_BY_PDO = 1 << 3
    NMT_INFO_SERVICES = 1 << 4
    EXTENDED_NMT_STATE_COMMANDS = 1 << 5
    DYNAMIC_PDO_MAPPING = 1 << 6
    NMT_SERVICE_BY_UDP_IP = 1 << 7
    CONFIGURATION_MANAGER = 1 << 8
    MULTIPLEXED_ACCESS = 1 << 9
    NODE_ID_SETUP_BY_SW = 1 << 10
    MN_BASIC_ETHERNET_MODE = 1 << 11
    ROUTING_TYPE_1 = 1 << 12
    ROUTING_TYPE_2 = 1 << 13


#: what this stack implements: isochronous, SDO over ASnd, PDO mappings rewritable by SDO
CELL_FEATURES = (FeatureFlag.ISOCHRONOUS | FeatureFlag.SDO_BY_ASND
                 | FeatureFlag.DYNAMIC_PDO_MAPPING)


class NodeAssignment(IntFlag):
    """NMT_NodeAssignment_AU32 bits (DS 301 §7.2.2.1.1, 0x1F81)."""

    NODE_EXISTS = 1 << 0
    NODE_IS_CN = 1 << 1
    START_CN = 1 << 2  # the MN may boot it
    MANDATORY_CN = 1 << 3
    KEEPALIVE = 1 << 4
    SW_VERSION_CHECK = 1 << 5
    SW_UPDATE = 1 << 6
    ASYNC_ONLY = 1 << 8
    MULTIPLEXED = 1 << 9
    VALID = 1 << 31


@dataclass(frozen=True)
class DeviceIdentity:
    """0x1000, 0x1008..0x100A and 0x1018 of one node (and its IdentResponse)."""

    device_type: int = 0  # NMT_DeviceType_U32: device profile number in bits 0..15
    vendor_id: int = 0
    product_code: int = 0
    revision_number: int = 0x0001_0000  # major.minor in the high/low 16 bits
    serial_number: int = 0
    device_name: str = "eplcell node"
    hardware_version: str = "emulated"
    software_version: str = "eplcell 0.1"


def _error_counter(index: int, name: str, threshold: int) -> Entry:
    """A DLL threshold counter record (DS 301 §4.7.4): +8 per error, −1 per good cycle."""
    return record(index, name, [
        Var(1, "CumulativeCnt_U32", T.UNSIGNED32, RW, 0),
        Var(2, "ThresholdCnt_U32", T.UNSIGNED32, RO, 0),
        Var(3, "Threshold_U32", T.UNSIGNED32, RW, threshold),
    ])


def _common(node_id: int, ident: DeviceIdentity, cycle_len_us: int) -> list[Entry]:
    return [
        var(0x1000, "NMT_DeviceType_U32", T.UNSIGNED32, CONST, ident.device_type),
        var(0x1001, "ERR_ErrorRegister_U8", T.UNSIGNED8, RO, 0, pdo=True),
        var(0x1006, "NMT_CycleLen_U32", T.UNSIGNED32, RW, cycle_len_us, low=1),
        var(0x1008, "NMT_ManufactDevName_VS", T.VISIBLE_STRING, CONST, ident.device_name),
        var(0x1009, "NMT_ManufactHwVers_VS", T.VISIBLE_STRING, CONST, ident.hardware_version),
        var(0x100A, "NMT_ManufactSwVers_VS", T.VISIBLE_STRING, CONST, ident.software_version),
        record(0x1018, "NMT_IdentityObject_REC", [
            Var(1, "VendorId_U32", T.UNSIGNED32, CONST, ident.vendor_id),
            Var(2, "ProductCode_U32", T.UNSIGNED32, CONST, ident.product_code),
            Var(3, "RevisionNo_U32", T.UNSIGNED32, CONST, ident.revision_number),
            Var(4, "SerialNo_U32", T.UNSIGNED32, CONST, ident.serial_number),
        ]),
        record(0x1020, "CFM_VerifyConfiguration_REC", [
            Var(1, "ConfDate_U32", T.UNSIGNED32, RW, 0),  # days since 1984-01-01
            Var(2, "ConfTime_U32", T.UNSIGNED32, RW, 0),  # ms since midnight
        ]),
    ]


def _pdo_channel(comm_index: int, map_index: int, kind: str, channel: int,
                 node: int) -> list[Entry]:
    """One PDO channel: communication record (0x14xx/0x18xx) + mapping array (0x16xx/0x1Axx)."""
    return [
        record(comm_index, f"PDO_{kind}CommParam_{channel:02X}h_REC", [
            Var(1, "NodeID_U8", T.UNSIGNED8, RW, node, high=254),
            Var(2, "MappingVersion_U8", T.UNSIGNED8, RW, 0),
        ]),
        array(map_index, f"PDO_{kind}MappParam_{channel:02X}h_AU64", T.UNSIGNED64,
              MAPPING_ENTRIES, "ObjectMapping", RW, 0, count_access=RW, count_default=0),
    ]


def rpdo_channel(channel: int, node: int) -> list[Entry]:
    """RPDO ``channel``: 0x1400+ch / 0x1600+ch; ``node`` the sender (0: the MN's PReq)."""
    return _pdo_channel(0x1400 + channel, 0x1600 + channel, "Rx", channel, node)


def tpdo_channel(channel: int, node: int) -> list[Entry]:
    """TPDO ``channel``: 0x1800+ch / 0x1A00+ch; ``node`` the PReq target (CN: 0, its PRes)."""
    return _pdo_channel(0x1800 + channel, 0x1A00 + channel, "Tx", channel, node)


def _dll_cn(threshold: int) -> list[Entry]:
    return [
        _error_counter(0x1C0B, "DLL_CNLossSoC_REC", threshold),
        _error_counter(0x1C0D, "DLL_CNLossPReq_REC", threshold),
        _error_counter(0x1C0F, "DLL_CNCRCError_REC", threshold),
        var(0x1C14, "DLL_LossOfFrameTolerance_U32", T.UNSIGNED32, RW,
            LOSS_OF_FRAME_TOLERANCE_NS),
    ]


def _nmt_common(node_id: int, features: int) -> list[Entry]:
    return [
        var(0x1F82, "NMT_FeatureFlags_U32", T.UNSIGNED32, CONST, int(features)),
        var(0x1F83, "NMT_EPLVersion_U8", T.UNSIGNED8, CONST, 0x20),
        var(0x1F8C, "NMT_CurrNMTState_U8", T.UNSIGNED8, RO, int(NMTState.NMT_GS_INITIALISING)),
        record(0x1F93, "NMT_EPLNodeID_REC", [
            Var(1, "NodeID_U8", T.UNSIGNED8, RO, node_id, low=1, high=254),
            Var(2, "NodeIDByHW_BOOL", T.BOOLEAN, RO, True),
        ]),
    ]


def cycle_timing(*, pres_max_latency_ns: int = 200_000, asnd_max_latency_ns: int = 200_000,
                 async_mtu: int = 300) -> Entry:
    """NMT_CycleTiming_REC (0x1F98): what the CN can do and the limits the MN sets it."""
    return record(0x1F98, "NMT_CycleTiming_REC", [
        Var(1, "IsochrTxMaxPayload_U16", T.UNSIGNED16, CONST, C_DLL_ISOCHR_MAX_PAYL),
        Var(2, "IsochrRxMaxPayload_U16", T.UNSIGNED16, CONST, C_DLL_ISOCHR_MAX_PAYL),
        Var(3, "PResMaxLatency_U32", T.UNSIGNED32, CONST, pres_max_latency_ns),
        Var(4, "PReqActPayloadLimit_U16", T.UNSIGNED16, RW, PAYLOAD_LIMIT,
            low=PAYLOAD_LIMIT, high=C_DLL_ISOCHR_MAX_PAYL),
        Var(5, "PResActPayloadLimit_U16", T.UNSIGNED16, RW, PAYLOAD_LIMIT,
            low=PAYLOAD_LIMIT, high=C_DLL_ISOCHR_MAX_PAYL),
        Var(6, "ASndMaxLatency_U32", T.UNSIGNED32, CONST, asnd_max_latency_ns),
        Var(7, "MultiplCycleCnt_U8", T.UNSIGNED8, RW, 0),
        Var(8, "AsyncMTU_U16", T.UNSIGNED16, RW, async_mtu, low=300, high=1500),
        Var(9, "Prescaler_U16", T.UNSIGNED16, RW, 2, high=1000),
    ])


def boot_time() -> Entry:
    """NMT_BootTime_REC (0x1F89, µs): the timeout of each step of a CN's boot-up (epl.boot).
    Sub 1..5 as openPOWERLINK's MN declares them; 6..9 DS 301's further MN timeouts. The
    defaults are epl.boot.BootTimes' (MNWaitNotAct 50 ms: the cell listens that long)."""
    from epl.boot import BOOT_TIME_FIELDS, BootTimes

    names = ("MNWaitNotAct_U32", "MNTimeoutPreOp1_U32", "MNWaitPreOp1_U32",
             "MNTimeoutPreOp2_U32", "MNTimeoutReadyToOp_U32", "MNIdentificationTimeout_U32",
             "MNSoftwareTimeout_U32", "MNConfigurationTimeout_U32", "MNStartCNTimeout_U32")
    d = BootTimes()
    return record(0x1F89, "NMT_BootTime_REC", [
        Var(i, n, T.UNSIGNED32, RW, getattr(d, f)) for i, (n, f) in
        enumerate(zip(names, BOOT_TIME_FIELDS), 1)])


def cn_communication(node_id: int, ident: DeviceIdentity, *, cycle_len_us: int = CYCLE_LEN_US,
                     loss_threshold: int = CELL_LOSS_THRESHOLD,
                     features: int = CELL_FEATURES) -> list[Entry]:
    """The communication objects of a CN: one RPDO (from the MN's PReq), one TPDO (its PRes)."""
    return (_common(node_id, ident, cycle_len_us)
            + rpdo_channel(0, 0) + tpdo_channel(0, 0)
            + _dll_cn(loss_threshold)
            + _nmt_common(node_id, features)
            + [cycle_timing(), program_download()])


def program_download() -> Entry:
    """PDL_DownloadProgData_ADOM (0x1F50): a program domain, the standard's way to load a
    CN's software by SDO; segmented transfers of any size go through it."""
    return array(0x1F50, "PDL_DownloadProgData_ADOM", T.DOMAIN, 1, "Program", RW)


def _per_cn_array(index: int, name: str, item: str, access: Access, values: dict[int, int],
                  default: int = 0) -> Entry:
    return array(index, name, T.UNSIGNED32, NODES, item, access, default, defaults=values)


def mn_communication(node_id: int, ident: DeviceIdentity, cns: Sequence[tuple[int,
                     DeviceIdentity]], *, cycle_len_us: int = CYCLE_LEN_US,
                     pres_timeout_ns: int = CELL_PRES_TIMEOUT_NS,
                     loss_threshold: int = CELL_LOSS_THRESHOLD,
                     features: int = CELL_FEATURES, mandatory: bool = True) -> list[Entry]:
    """The communication objects of the MN for the CNs ``cns`` (node ID, expected identity).

    Per CN it has one RPDO channel (its PRes, NodeID_U8 = the CN) and one TPDO channel (the
    PReq to it), in the order given; 0x1F84..0x1F88 hold the identities the MN checks.
    """
    ids = [n for n, _ in cns]
    assign = (NodeAssignment.NODE_EXISTS | NodeAssignment.NODE_IS_CN | NodeAssignment.START_CN
              | NodeAssignment.VALID | (NodeAssignment.MANDATORY_CN if mandatory else 0))
    entries = _common(node_id, ident, cycle_len_us)
    for ch, n in enumerate(ids):
        entries += rpdo_channel(ch, n)
    for ch, n in enumerate(ids):
        entries += tpdo_channel(ch, n)
    entries += [
        _error_counter(0x1C00, "DLL_MNCRCError_REC", loss_threshold),
        _error_counter(0x1C02, "DLL_MNCycTimeExceed_REC", loss_threshold),
        _per_cn_array(0x1C07, "DLL_MNCNLossPResCumCnt_AU32", "CumCnt", RW, {}),
        _per_cn_array(0x1C08, "DLL_MNCNLossPResThrCnt_AU32", "ThrCnt", RO, {}),
        _per_cn_array(0x1C09, "DLL_MNCNLossPResThreshold_AU32", "Threshold", RW, {},
                      loss_threshold),
        var(0x1C14, "DLL_LossOfFrameTolerance_U32", T.UNSIGNED32, RW,
            LOSS_OF_FRAME_TOLERANCE_NS),
        _per_cn_array(0x1F81, "NMT_NodeAssignment_AU32", "NodeAssignment", RW,
                      {n: int(assign) for n in ids}),
        _per_cn_array(0x1F84, "NMT_MNDeviceTypeIdList_AU32", "CNDeviceTypeId", RW,
                      {n: i.device_type for n, i in cns}),
        _per_cn_array(0x1F85, "NMT_MNVendorIdList_AU32", "CNVendorId", RW,
                      {n: i.vendor_id for n, i in cns}),
        _per_cn_array(0x1F86, "NMT_MNProductCodeList_AU32", "CNProductCode", RW,
                      {n: i.product_code for n, i in cns}),
        _per_cn_array(0x1F87, "NMT_MNRevisionNoList_AU32", "CNRevisionNo", RW,
                      {n: i.revision_number for n, i in cns}),
        _per_cn_array(0x1F88, "NMT_MNSerialNoList_AU32", "CNSerialNo", RW,
                      {n: i.serial_number for n, i in cns}),
        _per_cn_array(0x1F92, "NMT_MNCNPResTimeout_AU32", "CNPResTimeout", RW,
                      {n: pres_timeout_ns for n in ids}, pres_timeout_ns),
        boot_time(),
        array(0x1F22, "CFM_ConciseDcfList_ADOM", T.DOMAIN, NODES, "CNConciseDcfData", RW),
        _per_cn_array(0x1F26, "CFM_ExpConfDateList_AU32", "CNConfigurationDate", RW, {}),
        _per_cn_array(0x1F27, "CFM_ExpConfTimeList_AU32", "CNConfigurationTime", RW, {}),
    ]
    entries += _nmt_common(node_id, features)
    return entries


# --------------------------------------------------------------------------------------------
# The cell's nodes
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class NodeProfile:
    """One node of the cell: its ID, identity and every entry of its dictionary."""

    name: str
    node_id: int
    identity: DeviceIdentity
    communication: tuple[Entry, ...]
    application: tuple[Entry, ...] = field(default=())

    def extended(self, entries: Iterable[Entry]) -> "NodeProfile":
        """This profile plus application objects (0x2000+), as an appliance declares them."""
        return NodeProfile(self.name, self.node_id, self.identity, self.communication,
                           self.application + tuple(entries))

    @property
    def entries(self) -> tuple[Entry, ...]:
        return self.communication + self.application

    def object_dictionary(self) -> ObjectDictionary:
        """A fresh live dictionary with every entry at its default."""
        return ObjectDictionary(self.entries, node_id=self.node_id)


#: emulator identities: vendor 0 ("unknown", as openPOWERLINK's demos), distinct products
IDENTITIES: dict[str, DeviceIdentity] = {
    "mn": DeviceIdentity(0x0000_0000, 0, 0x0000_00F0, device_name="eplcell mn_panel"),
    # no CiA device profile: an event camera with the LDSI filter
    "camera": DeviceIdentity(0x0000_0000, 0, 0x0000_0001, device_name="eplcell cn_camera"),
    # CiA 402 drive profile (0x0192), additional information 2 = servo drive
    "drive": DeviceIdentity(0x0002_0192, 0, 0x0000_0002, device_name="eplcell cn_drive"),
    # CiA 401 generic I/O (0x0191) with digital inputs and outputs
    "io": DeviceIdentity(0x0003_0191, 0, 0x0000_0003, device_name="eplcell cn_io"),
}
_CN_IDS = {"camera": NODE_CAMERA, "drive": NODE_DRIVE, "io": NODE_IO}


def _build_profiles() -> dict[str, NodeProfile]:
    profiles = {name: NodeProfile(name, node, IDENTITIES[name],
                                  tuple(cn_communication(node, IDENTITIES[name])))
                for name, node in _CN_IDS.items()}
    cns = [(node, IDENTITIES[name]) for name, node in _CN_IDS.items()]
    profiles["mn"] = NodeProfile("mn", NODE_MN, IDENTITIES["mn"],
                                 tuple(mn_communication(NODE_MN, IDENTITIES["mn"], cns)))
    return profiles


#: node name -> profile; appliances replace their entry with ``.extended(...)``
NODE_PROFILES: dict[str, NodeProfile] = _build_profiles()


def node_profile(node: str | int) -> NodeProfile:
    """The profile of a node given by name (``mn``, ``camera`` ...) or node ID."""
    if isinstance(node, str) and node in NODE_PROFILES:
        return NODE_PROFILES[node]
    try:
        node_id = int(node, 0) if isinstance(node, str) else int(node)
    except ValueError:
        node_id = -1
    for p in NODE_PROFILES.values():
        if p.node_id == node_id:
            return p
    raise KeyError(f"no node {node!r}; known: "
                   + ", ".join(f"{p.name} ({p.node_id})" for p in NODE_PROFILES.values()))
