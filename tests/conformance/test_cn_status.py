"""The CN's asynchronous answers as openPOWERLINK's MN needs them: the StatusResponse size,
the ER/EC error-signalling handshake (DS 301 §6.5), 0x1020 in the IdentResponse.

A CN on the in-memory hub gets SoAs from a test MN port; the frames it sends are read back."""
from __future__ import annotations

import pytest

import epl
from epl import frames as fr
from epl.constants import NMTCommandId
from epl.constants import RequestedServiceId as R
from epl.device import CnDevice
from epl.dll.cn import CnConfig
from epl.profiles import node_profile
from epl.sdo.client import SdoClient
from epl.transport.memory import MemoryHub

#: openPOWERLINK's C_DLL_MINSIZE_STATUSRES: the Ethernet frame without CRC, header included
C_DLL_MINSIZE_STATUSRES = 72
ETH_HEADER = 14


@pytest.fixture()
def seg():
    hub = MemoryHub()
    mn = hub.attach(240)
    dev = CnDevice(hub.attach(2), CnConfig(2, cycle_us=1000), node_profile("drive")
                   .object_dictionary())
    yield hub, mn, dev
    hub.close()


def _drain(dev) -> None:
    for _ in range(50):  # poll takes one frame: take every queued one
        dev.cn.poll(0)


def _ask(mn, dev, svc: R, *, er: bool = False) -> bytes:
    mn.send(fr.encode(fr.SoA(nmt_status=0x6D, er=er, requested_service_id=svc,
                             requested_service_target=2)), epl.transport.Group.SOA)
    _drain(dev)
    while (rx := mn.recv(0.2)) is not None:
        if rx.frame[0] == 0x06 and rx.frame[2] == 2:
            return bytes(rx.frame)
    raise AssertionError(f"no answer to {svc.name}")


def test_status_response_is_as_long_as_openpowerlink_requires(seg) -> None:
    _, mn, dev = seg
    raw = _ask(mn, dev, R.STATUS_REQUEST)
    assert ETH_HEADER + len(raw) >= C_DLL_MINSIZE_STATUSRES
    res = epl.decode(raw)
    assert isinstance(res, fr.StatusResponse) and res.error_entries == ()


def test_error_signalling_handshake_completes(seg) -> None:
    """The MN's side as openPOWERLINK runs it: ER = 1 until EC = 1 was seen on a second
    request, then ER = 0 until EC = 0."""
    _, mn, dev = seg
    # after its reset the CN says EC = 1: the MN can tell it rebooted
    assert epl.decode(_ask(mn, dev, R.STATUS_REQUEST)).ec
    er, seen_ec1, requests = True, 0, 0
    while requests < 10:
        res = epl.decode(_ask(mn, dev, R.STATUS_REQUEST, er=er))
        requests += 1
        if er and res.ec:
            seen_ec1 += 1
            if seen_ec1 >= 2:
                er = False
        elif not er and not res.ec:
            break
    else:
        raise AssertionError("the CN never answered EC = 0 after ER = 0")
    assert requests <= 4
    # an identification after a reset shows EC = 1 again
    mn.send(fr.encode(fr.NMTCommand(dst=2, command_id=NMTCommandId.NMT_RESET_NODE)),
            epl.transport.Group.ASND)
    _drain(dev)
    assert epl.decode(_ask(mn, dev, R.IDENT_REQUEST)).ec


def test_error_entry_toggles_en_until_acknowledged(seg) -> None:
    _, mn, dev = seg
    dev.cn.add_error(fr.ErrorEntry(0x1001, 0x8235))
    assert dev.cn.status.en
    res = epl.decode(_ask(mn, dev, R.STATUS_REQUEST))
    assert res.en and [e.error_code for e in res.error_entries] == [0x8235]
    dev.cn.add_error(fr.ErrorEntry(0x1001, 0x8236))  # not acknowledged yet: EN stays
    assert dev.cn.status.en


def test_ident_response_reports_the_configuration_written_to_0x1020(seg) -> None:
    _, mn, dev = seg
    client = SdoClient(240, lambda f: mn.send(fr.encode(f), epl.transport.Group.ASND))
    futs = [client.write(2, 0x1020, 1, (0x3124).to_bytes(4, "little")),
            client.write(2, 0x1020, 2, (0x03735955).to_bytes(4, "little"))]
    for _ in range(400):
        if all(f.done() for f in futs):
            break
        _drain(dev)
        # invite the CN to send its SDO answers, as the MN's asynchronous slot does
        mn.send(fr.encode(fr.SoA(requested_service_id=R.UNSPECIFIED_INVITE,
                                 requested_service_target=2)), epl.transport.Group.SOA)
        _drain(dev)
        while (rx := mn.recv(0)) is not None:
            f = epl.decode(rx.frame)
            if isinstance(f, fr.Sdo):
                client.handle(f)
        client.tick()
    assert [f.result(0) for f in futs] == [None, None]
    ident = epl.decode(_ask(mn, dev, R.IDENT_REQUEST))
    assert (ident.verify_configuration_date, ident.verify_configuration_time) == (
        0x3124, 0x03735955)


def test_an_invitation_that_waited_in_the_socket_is_not_answered(seg) -> None:
    """An SoA older than a cycle when the CN reads it (the node was starting, stopped or
    starved) is counted and dropped, as a stale PReq is: answering each queued one put a burst
    of ASnds into later asynchronous phases (a starting camera sent 14 IdentResponses in a row
    and broke the MN's SDO handshake with it). A fresh one is answered (the control)."""
    import time

    _, mn, dev = seg
    for _ in range(3):
        mn.send(fr.encode(fr.SoA(nmt_status=0x6D, requested_service_id=R.IDENT_REQUEST,
                                 requested_service_target=2)), epl.transport.Group.SOA)
    time.sleep(0.003)  # three cycles of 1 ms in the socket
    _drain(dev)
    assert dev.cn.counters.soa_stale == 3
    assert mn.recv(0.05) is None, "a stale invitation was answered"
    assert isinstance(epl.decode(_ask(mn, dev, R.IDENT_REQUEST)), fr.IdentResponse)
    assert dev.cn.counters.soa_stale == 3
