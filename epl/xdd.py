"""XML Device Description of a node (EPSG DS 311): what configuration tools read.

:func:`to_xdd` writes an ``ISO15745ProfileContainer`` with the two profiles DS 311 asks for:
the device profile (identity) and the communication network profile, whose
``ApplicationLayers/ObjectList`` lists every entry of the object dictionary as ``Object`` /
``SubObject`` elements (index, name, objectType, dataType with the DS 311 hex codes,
accessType, defaultValue, PDOmapping, lowLimit/highLimit), followed by the
``NetworkManagement`` features. The layout follows the XDD files openPOWERLINK ships for
openCONFIGURATOR. With ``actual=True`` each entry also carries its current value as
``actualValue`` (the XDC form: a configured device).

:func:`read_object_list` parses an XDD's object list back (tests, tools).
"""
from __future__ import annotations

import datetime as _dt
import xml.etree.ElementTree as ET
from dataclasses import dataclass

from epl.od import Access, DataType, Entry, ObjectDictionary, ObjectType, Value, Var
from epl.profiles import CELL_FEATURES, MAPPING_ENTRIES, DeviceIdentity, NodeProfile

NS = "http://www.ethernet-powerlink.org"
XSI = "http://www.w3.org/2001/XMLSchema-instance"

#: DS 311 element names of the data types in DataTypeList
_TYPE_ELEMENT = {
    DataType.BOOLEAN: "Boolean", DataType.INTEGER8: "Integer8", DataType.INTEGER16: "Integer16",
    DataType.INTEGER32: "Integer32", DataType.UNSIGNED8: "Unsigned8",
    DataType.UNSIGNED16: "Unsigned16", DataType.UNSIGNED32: "Unsigned32",
    DataType.REAL32: "Real32", DataType.VISIBLE_STRING: "Visible_String",
    DataType.OCTET_STRING: "Octet_String", DataType.DOMAIN: "Domain",
    DataType.REAL64: "Real64", DataType.INTEGER64: "Integer64",
    DataType.UNSIGNED64: "Unsigned64",
}
_HEX_TYPES = frozenset({DataType.UNSIGNED32, DataType.UNSIGNED64})


def format_value(t: DataType, v: Value) -> str:
    """A value as DS 311 writes it: decimal, 0x-hex for UNSIGNED32/64 and octet strings."""
    if t is DataType.BOOLEAN:
        return "true" if v else "false"
    if t in _HEX_TYPES:
        return f"0x{v:0{16 if t is DataType.UNSIGNED64 else 8}X}"
    if t in (DataType.REAL32, DataType.REAL64):
        return repr(float(v))  # type: ignore[arg-type]
    if t is DataType.VISIBLE_STRING:
        return str(v)
    if t in (DataType.OCTET_STRING, DataType.DOMAIN):
        return "0x" + bytes(v).hex().upper()  # type: ignore[arg-type]
    return str(int(v))  # type: ignore[arg-type]


def parse_value(t: DataType, text: str) -> Value:
    """The inverse of :func:`format_value` (accepts decimal or 0x-hex integers)."""
    if t is DataType.BOOLEAN:
        return text.strip().lower() in ("true", "1")
    if t in (DataType.REAL32, DataType.REAL64):
        return float(text)
    if t is DataType.VISIBLE_STRING:
        return text
    if t in (DataType.OCTET_STRING, DataType.DOMAIN):
        return bytes.fromhex(text[2:] if text.lower().startswith("0x") else text)
    return int(text, 0)


def _pdo_mapping(v: Var) -> str:
    if not v.pdo:
        return "no"
    if v.access is Access.RO or v.access is Access.CONST:
        return "TPDO"
    if v.access is Access.WO:
        return "RPDO"
    return "optional"


def _attrs(v: Var, od: ObjectDictionary | None, key: tuple[int, int] | None) -> dict[str, str]:
    a = {"objectType": str(int(ObjectType.VAR)), "dataType": f"{int(v.data_type):04X}",
         "accessType": v.access.value, "PDOmapping": _pdo_mapping(v)}
    if v.low is not None:
        a["lowLimit"] = format_value(v.data_type, v.low)
    if v.high is not None:
        a["highLimit"] = format_value(v.data_type, v.high)
    if v.default is not None and v.default not in (b"",):
        a["defaultValue"] = format_value(v.data_type, v.default)
    if od is not None and key is not None:
        value = od.values[key]
        if value not in (b"",):
            a["actualValue"] = format_value(v.data_type, value)
    return a


def _object(parent: ET.Element, e: Entry, od: ObjectDictionary | None) -> None:
    if e.object_type is ObjectType.VAR:
        v = e.subs[0]
        ET.SubElement(parent, "Object", {"index": f"{e.index:04X}", "name": e.name,
                                         **_attrs(v, od, (e.index, 0) if od else None)})
        return
    a = {"index": f"{e.index:04X}", "name": e.name, "objectType": str(int(e.object_type))}
    if e.object_type is ObjectType.ARRAY and len(e.subs) > 1:
        a["dataType"] = f"{int(e.subs[1].data_type):04X}"
    obj = ET.SubElement(parent, "Object", a)
    for v in e.subs:
        ET.SubElement(obj, "SubObject", {"subIndex": f"{v.sub:02X}", "name": v.name,
                                         **_attrs(v, od, (e.index, v.sub) if od else None)})


def _header(profile: ET.Element, ident: str, name: str, class_id: str) -> None:
    h = ET.SubElement(profile, "ProfileHeader")
    for tag, text in (("ProfileIdentification", ident), ("ProfileRevision", "1"),
                      ("ProfileName", name), ("ProfileSource", None),
                      ("ProfileClassID", class_id)):
        ET.SubElement(h, tag).text = text
    ref = ET.SubElement(h, "ISO15745Reference")
    for tag, text in (("ISO15745Part", "4"), ("ISO15745Edition", "1"),
                      ("ProfileTechnology", "Powerlink")):
        ET.SubElement(ref, tag).text = text


def _body(profile: ET.Element, xsi_type: str, file_name: str, today: _dt.date) -> ET.Element:
    return ET.SubElement(profile, "ProfileBody", {
        f"{{{XSI}}}type": xsi_type, "fileName": file_name, "fileCreator": "eplcell",
        "fileCreationDate": today.isoformat(), "fileCreationTime": "00:00:00+00:00",
        "fileVersion": "01.00", "supportedLanguages": "en"})


@dataclass(frozen=True)
class XddInfo:
    """What the XDD says beyond the dictionary."""

    name: str
    identity: DeviceIdentity
    is_mn: bool
    features: int = CELL_FEATURES
    cycle_time_min_us: int = 400


def to_xdd(od: ObjectDictionary, info: XddInfo, *, actual: bool = False,
           today: _dt.date | None = None) -> str:
    """The XDD (or, with ``actual``, XDC-style) text of one node's dictionary."""
    today = today or _dt.date.today()
    ident = info.identity
    file_name = f"{ident.vendor_id:08X}_eplcell_{info.name}.xdd"
    ET.register_namespace("", NS)
    ET.register_namespace("xsi", XSI)
    root = ET.Element("ISO15745ProfileContainer", {
        f"{{{XSI}}}schemaLocation": f"{NS} Powerlink_Main.xsd"})

    dev = ET.SubElement(root, "ISO15745Profile")
    _header(dev, "Powerlink_Device_Profile", f"eplcell {info.name} device profile", "Device")
    body = _body(dev, "ProfileBody_Device_Powerlink", file_name, today)
    di = ET.SubElement(body, "DeviceIdentity")
    ET.SubElement(di, "vendorName").text = "eplcell (emulated)"
    ET.SubElement(di, "vendorID").text = f"0x{ident.vendor_id:08X}"
    ET.SubElement(di, "productName").text = ident.device_name
    ET.SubElement(di, "productID").text = f"0x{ident.product_code:08X}"
    for kind, text in (("HW", ident.hardware_version), ("SW", ident.software_version)):
        ET.SubElement(di, "version", {"versionType": kind}).text = text
    fn = ET.SubElement(body, "DeviceFunction")
    ch = ET.SubElement(ET.SubElement(ET.SubElement(fn, "capabilities"), "characteristicsList"),
                       "characteristic")
    ET.SubElement(ET.SubElement(ch, "characteristicName"), "label", {"lang": "en"}).text = \
        "Transfer rate"
    ET.SubElement(ET.SubElement(ch, "characteristicContent"), "label", {"lang": "en"}).text = \
        "100 MBit/s"

    com = ET.SubElement(root, "ISO15745Profile")
    _header(com, "Powerlink_Communication_Profile",
            f"eplcell {info.name} communication profile", "CommunicationNetwork")
    body = _body(com, "ProfileBody_CommunicationNetwork_Powerlink", file_name, today)
    app = ET.SubElement(body, "ApplicationLayers")
    ET.SubElement(ET.SubElement(app, "identity"), "vendorID").text = f"0x{ident.vendor_id:08X}"
    types = ET.SubElement(app, "DataTypeList")
    for t in sorted(_TYPE_ELEMENT):
        ET.SubElement(ET.SubElement(types, "defType", {"dataType": f"{int(t):04X}"}),
                      _TYPE_ELEMENT[t])
    objects = ET.SubElement(app, "ObjectList")
    for e in od:
        _object(objects, e, od if actual else None)
    ET.SubElement(body, "TransportLayers")
    nm = ET.SubElement(body, "NetworkManagement")
    ET.SubElement(nm, "GeneralFeatures", {
        "DLLFeatureMN": _bool(info.is_mn),
        "NMTBootTimeNotActive": "9000000",
        "NMTCycleTimeMin": str(info.cycle_time_min_us),
        "NMTCycleTimeMax": "4294967295",
        "NMTErrorEntries": "2",
        "NWLIPSupport": "false",
        "SDOServer": "true",
        "SDOClient": _bool(info.is_mn),
        "SDOMaxConnections": "8" if info.is_mn else "2",
        "SDOCmdReadAllByIndex": "false", "SDOCmdWriteAllByIndex": "false",
        "SDOCmdReadByName": "false", "SDOCmdWriteByName": "false",
        "SDOCmdReadMultParam": "false", "SDOCmdWriteMultParam": "false",
        # DS 311 has no attribute for dynamic mapping or the extended NMT commands: 0x1F82
        # (NMT_FeatureFlags_U32) in the object list says it; here the channel capacities
        "NMTNodeIDByHW": "true",
        "PDORPDOChannels": str(len(_channels(od, 0x1400))),
        "PDORPDOChannelObjects": str(MAPPING_ENTRIES),
        "PDOTPDOChannelObjects": str(MAPPING_ENTRIES),
        "PDOSelfReceipt": "false",
    })
    if info.is_mn:
        # the MN's timing attributes (DS 311 requires them), 0 as openPOWERLINK's MN gives them
        ET.SubElement(nm, "MNFeatures", {
            "DLLMNFeatureMultiplex": "false", "DLLMNPResChaining": "false",
            "NMTSimpleBoot": "false", "NMTMNSoC2PReq": "0", "NMTMNPRes2PReq": "0",
            "NMTMNPRes2PRes": "0", "NMTMNPResTx2SoA": "0", "NMTMNPResRx2SoA": "0",
            "NMTMNSoA2ASndTx": "0", "NMTMNASnd2SoC": "0", "NMTNetTime": "true",
            "NMTRelativeTime": "true", "PDOTPDOChannels": str(len(_channels(od, 0x1800)))})
    else:
        ET.SubElement(nm, "CNFeatures", {"DLLCNFeatureMultiplex": "false",
                                         "DLLCNPResChaining": "false",
                                         "NMTCNSoC2PReq": "0"})
    ET.SubElement(nm, "Diagnostic")
    for el in root.iter():  # every element lives in the POWERLINK namespace (the default)
        if not el.tag.startswith("{"):
            el.tag = f"{{{NS}}}{el.tag}"
    ET.indent(root, space="  ")
    return "<?xml version=\"1.0\" encoding=\"utf-8\"?>\n" + ET.tostring(root, "unicode") + "\n"


def _bool(b: bool) -> str:
    return "true" if b else "false"


def profile_xdd(profile: NodeProfile, *, actual: bool = False,
                od: ObjectDictionary | None = None) -> str:
    """The XDD of one of the cell's nodes (a fresh dictionary, or ``od`` if given)."""
    return to_xdd(od or profile.object_dictionary(),
                  XddInfo(profile.name, profile.identity, profile.node_id == 240),
                  actual=actual)


@dataclass(frozen=True)
class XddObject:
    """One (sub-)object as an XDD lists it."""

    index: int
    sub: int
    name: str
    object_type: int
    data_type: DataType | None
    access: str | None
    pdo_mapping: str | None
    default: Value | None
    actual: Value | None
    low: Value | None
    high: Value | None


def read_object_list(text: str) -> dict[tuple[int, int], XddObject]:
    """Every Object (sub 0 of a VAR) and SubObject of an XDD, keyed (index, sub).

    Records and arrays also appear under ``(index, -1)`` with their name and object type.
    """
    root = ET.fromstring(text)
    out: dict[tuple[int, int], XddObject] = {}
    for obj in root.iter(f"{{{NS}}}Object"):
        index = int(obj.get("index", ""), 16)
        subs = obj.findall(f"{{{NS}}}SubObject")
        if not subs:
            out[(index, 0)] = _xdd_object(index, 0, obj)
            continue
        out[(index, -1)] = _xdd_object(index, -1, obj)
        for s in subs:
            sub = int(s.get("subIndex", ""), 16)
            out[(index, sub)] = _xdd_object(index, sub, s)
    return out


def _xdd_object(index: int, sub: int, el: ET.Element) -> XddObject:
    dt = el.get("dataType")
    t = DataType(int(dt, 16)) if dt else None

    def val(name: str) -> Value | None:
        raw = el.get(name)
        return parse_value(t, raw) if raw is not None and t is not None else None
    return XddObject(index, sub, el.get("name", ""), int(el.get("objectType", "0")), t,
                     el.get("accessType"), el.get("PDOmapping"), val("defaultValue"),
                     val("actualValue"), val("lowLimit"), val("highLimit"))


def _channels(od: ObjectDictionary, comm_base: int) -> list[int]:
    """The PDO communication records (0x1400.. RPDO, 0x1800.. TPDO) the dictionary has."""
    return [i for i in range(comm_base, comm_base + 0x100) if i in od]
