"""The fast path and the scapy layers agree byte for byte, for every frame type.

The scapy layers (epl/scapy_layers.py) are declared independently from DS 301's tables; here
each random frame object is built both ways from the same field values and the bytes must be
identical, and scapy must dissect the fast path's bytes (bare, in an Ethernet frame padded to
60 octets, and in a POWERLINK/UDP datagram) back to the same field values.
"""
from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from scapy.layers.inet import IP, UDP
from scapy.layers.l2 import Ether

import epl
from epl.constants import ETH_MIN_FRAME, MAC_ASND, UDP_PORT_EPL
from epltools.scapy_layers import EPL, from_frame, to_values
from tests.epl.frame_strategies import BY_TYPE

SETTINGS = settings(max_examples=100, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
TYPES = list(BY_TYPE)


def expected_values(frame: epl.Frame, padding: int = 0) -> dict:
    """The frame's fields as :func:`to_values` reports them; ``padding`` zero octets after
    the frame land in the NMT data fields, which run to the end of the frame."""
    v = frame._asdict()
    if "error_entries" in v:
        v["error_entries"] = tuple(e._asdict() for e in v["error_entries"])
    if v.get("command") is not None:
        v["command"] = v["command"]._asdict()
    for name in ("requested_command_data", "command_data"):
        if name in v:
            v[name] += bytes(padding)
    return {k: (int(x) if isinstance(x, int) and not isinstance(x, bool) else x)
            for k, x in v.items()}


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
def test_fast_path_encodes_as_scapy_builds(cls: type) -> None:
    @SETTINGS
    @given(BY_TYPE[cls])
    def check(frame: epl.Frame) -> None:
        assert frame.encode() == bytes(from_frame(frame))

    check()


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
def test_scapy_dissects_fast_path_bytes_to_the_same_values(cls: type) -> None:
    @SETTINGS
    @given(BY_TYPE[cls])
    def check(frame: epl.Frame) -> None:
        kind, values = to_values(EPL(frame.encode()))
        assert kind == cls.__name__
        assert values == expected_values(frame)

    check()


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
def test_scapy_dissects_padded_ethernet_and_udp(cls: type) -> None:
    @settings(SETTINGS, max_examples=40)
    @given(BY_TYPE[cls])
    def check(frame: epl.Frame) -> None:
        raw = frame.encode()
        eth = (MAC_ASND + bytes(6) + b"\x88\xab" + raw).ljust(ETH_MIN_FRAME, b"\0")
        pad = len(eth) - 14 - len(raw)
        assert to_values(Ether(eth)) == (cls.__name__, expected_values(frame, pad))
        dgram = bytes(IP(src="127.0.0.1", dst="127.0.0.1")
                      / UDP(sport=UDP_PORT_EPL, dport=UDP_PORT_EPL) / raw)
        assert to_values(IP(dgram)) == (cls.__name__, expected_values(frame))
        # and the fast path reads what scapy builds
        assert epl.decode(bytes(from_frame(frame))) == frame

    check()


def test_udp_binding_works_in_both_directions() -> None:
    raw = epl.SoA().encode()
    for sport, dport in ((UDP_PORT_EPL, 40000), (40000, UDP_PORT_EPL)):
        pkt = IP(bytes(IP() / UDP(sport=sport, dport=dport) / raw))
        assert pkt.haslayer(EPL), (sport, dport)


def test_building_a_stack_fills_in_the_dispatch_fields() -> None:
    from epltools.scapy_layers import EPLASnd, EPLSoA, EPLStatusResponse

    assert bytes(EPL() / EPLSoA())[0] == 0x05
    assert bytes(EPL() / EPLASnd() / EPLStatusResponse())[3] == 0x02
    eth = Ether(bytes(Ether() / EPL() / EPLSoA()))
    assert eth.type == 0x88AB and eth.haslayer(EPLSoA)
