"""`eplcell xdd` output as openCONFIGURATOR reads it: valid against the EPSG DS 311 schema
(Powerlink_Main.xsd and the files beside it, openCONFIGURATOR's resources/xddschema; not in
this repository: point EPLCELL_DS311_XSD at Powerlink_Main.xsd to run that test, see
docs/interop.md), and, always, the network-management part shaped as in the XDDs
openPOWERLINK ships (the attribute names DS 311 declares for each element)."""
from __future__ import annotations

import os
import xml.etree.ElementTree as ET

import pytest

from eplcell.appliance_profiles import appliance_profile
from epl.xdd import profile_xdd

NS = "{http://www.ethernet-powerlink.org}"
XSI_TYPE = "{http://www.w3.org/2001/XMLSchema-instance}type"
NODES = ("mn", "camera", "drive", "io")

#: the attributes DS 311 declares (ProfileBody_CommunicationNetwork_Powerlink.xsd)
GENERAL = frozenset("""CFMConfigManager DLLErrBadPhysMode DLLErrMacBuffer DLLFeatureCN
DLLFeatureMN NMTBootTimeNotActive NMTCycleTimeGranularity NMTCycleTimeMax NMTCycleTimeMin
NMTMinRedCycleTime NMTEmergencyQueueSize NMTErrorEntries NMTFlushArpEntry NMTNetHostNameSet
NMTMaxCNNodeID NMTMaxCNNumber NMTMaxHeartbeats NMTNodeIDByHW NMTProductCode
NMTPublishActiveNodes NMTPublishConfigNodes NMTPublishEmergencyNew NMTPublishNodeState
NMTPublishOperational NMTPublishPreOp1 NMTPublishPreOp2 NMTPublishReadyToOp NMTPublishStopped
NMTPublishTime NMTRevisionNo NWLForward NWLICMPSupport NWLIPSupport PDOGranularity
PDOMaxDescrMem PDORPDOChannelObjects PDORPDOChannels PDORPDOCycleDataLim PDORPDOOverallObjects
PDOSelfReceipt PDOTPDOChannelObjects PDOTPDOCycleDataLim PDOTPDOOverallObjects PHYExtEPLPorts
PHYHubDelay PHYHubIntegrated PHYHubJitter RT1RT1SecuritySupport RT1RT1Support RT2RT2Support
SDOClient SDOCmdFileRead SDOCmdFileWrite SDOCmdLinkName SDOCmdReadAllByIndex SDOCmdReadByName
SDOCmdReadMultParam SDOCmdWriteAllByIndex SDOCmdWriteByName SDOCmdWriteMultParam
SDOMaxConnections SDOMaxParallelConnections SDOSeqLayerTxHistorySize SDOServer""".split())
MN = frozenset("""DLLErrMNMultipleMN DLLMNFeatureMultiplex DLLMNPResChaining DLLMNFeaturePResTx
NMTMNASnd2SoC NMTMNBasicEthernet NMTMNMultiplCycMax NMTMNPRes2PReq NMTMNPRes2PRes
NMTMNPResRx2SoA NMTMNPResTx2SoA NMTMNSoA2ASndTx NMTMNSoC2PReq NMTNetTime NMTNetTimeIsRealTime
NMTRelativeTime NMTSimpleBoot PDOTPDOChannels""".split())
MN_REQUIRED = frozenset("""NMTMNASnd2SoC NMTMNPRes2PReq NMTMNPRes2PRes NMTMNPResRx2SoA
NMTMNPResTx2SoA NMTMNSoA2ASndTx NMTMNSoC2PReq""".split())
CN = frozenset("DLLCNFeatureMultiplex DLLCNPResChaining NMTCNSoC2PReq".split())


def _xdd(name: str) -> ET.Element:
    return ET.fromstring(profile_xdd(appliance_profile(name)))


@pytest.mark.parametrize("name", NODES)
def test_network_management_as_ds311_declares_it(name: str) -> None:
    root = _xdd(name)
    bodies = [p.find(f"{NS}ProfileBody") for p in root.findall(f"{NS}ISO15745Profile")]
    assert [b.get(XSI_TYPE) for b in bodies] == [
        "ProfileBody_Device_Powerlink", "ProfileBody_CommunicationNetwork_Powerlink"]
    nm = bodies[1].find(f"{NS}NetworkManagement")
    kids = [c.tag.removeprefix(NS) for c in nm]
    features = "MNFeatures" if name == "mn" else "CNFeatures"
    assert kids == ["GeneralFeatures", features, "Diagnostic"]
    assert set(nm.find(f"{NS}GeneralFeatures").attrib) <= GENERAL
    got = set(nm.find(f"{NS}{features}").attrib)
    assert got <= (MN if name == "mn" else CN)
    if name == "mn":
        assert MN_REQUIRED <= got


@pytest.mark.skipif(not os.environ.get("EPLCELL_DS311_XSD"),
                    reason="EPLCELL_DS311_XSD (Powerlink_Main.xsd) not given")
@pytest.mark.parametrize("name", NODES)
def test_valid_against_the_ds311_schema(name: str, tmp_path) -> None:
    xmlschema = pytest.importorskip("xmlschema")
    schema = xmlschema.XMLSchema(os.environ["EPLCELL_DS311_XSD"])
    f = tmp_path / f"{name}.xdd"
    f.write_text(profile_xdd(appliance_profile(name)), encoding="utf-8")
    errors = [f"{e.path}: {e.reason}" for e in schema.iter_errors(str(f))]
    assert not errors, errors[:5]
