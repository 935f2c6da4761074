"""openPOWERLINK V2.7.2 as the peer, played back from captures (tests/vectors/openpowerlink/,
see its README): a replayed openPOWERLINK MN brings our CN to OPERATIONAL; our MN boots a
replayed openPOWERLINK CN to OPERATIONAL. No openPOWERLINK needed: these run in CI."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

import epl
from epl import frames as fr
from epl.constants import NMTState as S
from epl.device import CnDevice, MnDevice
from epl.dll.cn import CnConfig
from epl.dll.mn import CnSpec, MnConfig
from epl.profiles import node_profile
from epl.runtime.process import identity_from_od
from epl.transport.memory import MemoryHub
from epltools.replay import ReplayedCn, ReplayedMn, powerlink_frames

VECTORS = Path(__file__).parents[1] / "vectors" / "openpowerlink"


def _camera_cn(hub: MemoryHub) -> CnDevice:
    import appliances.cn_camera.process_data as pd

    od = pd.LAYOUT.cn_profile(node_profile("camera")).object_dictionary()
    pd.LAYOUT.configure_cn(od)
    return CnDevice(hub.attach(1), CnConfig(1, cycle_us=50_000, identity=identity_from_od(od)), od)


@pytest.mark.timeout(60)
def test_replayed_openpowerlink_mn_brings_our_cn_to_operational() -> None:
    """openPOWERLINK's demo MN (Demo_3CN CDC, 50 ms) as it booted its own CN 1: reset,
    identification, error signalling (ER = 1, then 0), configuration, NMTResetConfiguration,
    NMTEnableReadyToOperate, NMTStartNode, the cycle. Our CN answers each frame."""
    mn_frames = ReplayedMn(powerlink_frames(VECTORS / "oplk_mn_oplk_cn.pcap"))
    with MemoryHub() as hub:
        mn = hub.attach(240)
        dev = _camera_cn(hub)
        states, status, pres_in_op = [], [], 0
        for f in mn_frames:
            hub.inject(1, f, src=240)
            for _ in range(4):
                dev.cn.poll(0)
            if not states or states[-1] != dev.cn.state:
                states.append(dev.cn.state)
            while (rx := mn.recv(0)) is not None:
                out = bytes(rx.frame)
                if out[0] & 0x7F == 0x04 and dev.cn.state == S.OPERATIONAL:
                    pres_in_op += 1
                elif out[0] == 0x06 and out[3] == 0x02:
                    status.append(epl.decode(out))
    assert S.OPERATIONAL in states, states
    assert states.index(S.READY_TO_OPERATE) < states.index(S.OPERATIONAL)
    assert pres_in_op > 10
    # every StatusResponse is one openPOWERLINK's MN takes, and EC followed its ER
    assert status and all(len(s.encode()) >= fr.STATUS_RESPONSE_MIN_LEN for s in status)
    assert status[-1].ec is False and any(s.ec for s in status)


@pytest.mark.timeout(60)
def test_our_mn_boots_a_replayed_openpowerlink_cn() -> None:
    """openPOWERLINK's demo CN 1 as it answered our MN (10 ms): its IdentResponse (product 0,
    revision 2: a foreign device, no identity check), its SDO answers to the configuration,
    its PRes in each state. Our MN leads it to OPERATIONAL and polls it there."""
    peer = ReplayedCn(powerlink_frames(VECTORS / "ourmn_oplk_cn.pcap"))
    with MemoryHub() as hub:
        port = hub.attach(1)
        od = node_profile("mn").object_dictionary()
        od.set(0x1006, 0, 10_000)
        mn = MnDevice(hub.attach(240), [CnSpec(1, mandatory=True, pres_timeout_us=5000)],
                      MnConfig(cycle_us=10_000, boot_listen_ms=5), od)
        stop = threading.Event()

        def serve() -> None:
            while not stop.is_set():
                rx = port.recv(0.01)
                if rx is None:
                    continue
                answer = peer.handle(bytes(rx.frame))
                if answer is not None:
                    dst = epl.transport.Group.PRES if answer[0] & 0x7F == 0x04 \
                        else epl.transport.Group.ASND
                    port.send(answer, dst)

        threads = [threading.Thread(target=serve, daemon=True),
                   threading.Thread(target=mn.mn.run, args=(stop.is_set,), daemon=True)]
        for t in threads:
            t.start()
        try:
            end = time.monotonic() + 30
            view = mn.mn.cns[1]
            while time.monotonic() < end and not (
                    mn.mn.state == S.OPERATIONAL and view.state == S.OPERATIONAL
                    and view.pres_received > 20):
                time.sleep(0.05)
        finally:
            stop.set()
            for t in threads:
                t.join(5)
    assert mn.mn.state == S.OPERATIONAL
    assert view.state == S.OPERATIONAL and mn.mn.boot.cn[1].step.name == "OPERATIONAL"
    assert view.ident is not None and view.ident.product_code == 0
    assert peer.counters["pres"] > 20 and peer.counters["nmt_21"] == 1  # one StartNode
