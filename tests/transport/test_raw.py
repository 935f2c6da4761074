"""Raw Ethernet: real frames across veths and a bridge between network namespaces."""
from __future__ import annotations

import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from epl.clock import now_ns
from epl.constants import ETH_MIN_FRAME, MAC_PRES, MAC_SOC
from epl.transport import Group, open_transport
from epl.transport.raw import RING_FRAME, RawCapture, node_mac

pytestmark = pytest.mark.netns
ROOT = Path(__file__).resolve().parents[2]
SOC = bytes([0x01, 0xFF, 0xF0, 0x00, 0x00])
SENTINEL = bytes([0x05, 0xFF, 0xF0, 0xEE])

SENDER = textwrap.dedent(
    """
    import sys
    from epl.clock import now_ns
    from epl.transport import Group, open_transport
    with open_transport("raw", ifname="epl0", node_id=240) as t:
        print("ready", flush=True)
        sys.stdin.readline()
        before = now_ns()
        t.send(bytes.fromhex(sys.argv[1]), Group.SOC)
        t.send(bytes.fromhex(sys.argv[2]), 1)
        after = now_ns()
        print(before, after, flush=True)
        sys.stdin.readline()
    """
)


def raw(seg, node, **kw):
    with seg.inside(node):
        return open_transport("raw", ifname="epl0", node_id=node, **kw)


@pytest.mark.parametrize("segment", [{"nodes": (240, 1)}], indirect=True)
def test_frames_from_a_process_in_another_namespace(segment):
    """A sender *process* in the MN's namespace; the CN receives through veth, bridge, veth."""
    cn = raw(segment, 1)
    with segment.inside(1):
        tap = RawCapture("epl0")
    preq = bytes([0x03, 0x01, 0xF0]) + bytes(range(1, 61))  # longer than the Ethernet minimum
    sender = segment.popen(
        240,
        [sys.executable, "-c", SENDER, SOC.hex(), preq.hex()],
        cwd=ROOT,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert sender.stdout.readline().strip() == "ready"
        sender.stdin.write("go\n")
        sender.stdin.flush()
        soc, unicast = cn.recv(5.0), None
        assert soc is not None
        soc = soc.detach()
        unicast = cn.recv(5.0)
        t_receipt = now_ns()
        before, after = map(int, sender.stdout.readline().split())
        # the frames: SoC padded to the Ethernet minimum with zeros, the long PReq untouched
        assert soc.frame.tobytes() == SOC + bytes(ETH_MIN_FRAME - 14 - len(SOC))
        assert unicast.frame.tobytes() == preq
        assert soc.src_addr == node_mac(240) and soc.src_node == 240
        # kernel stamps: real-time ns taken between the sender's send and our receipt
        for r in (soc, unicast):
            assert before <= r.t_ns <= t_receipt
            assert r.t_ns - after < 50_000_000, "stamp far from the wall clock of the send"
        # the Ethernet frames themselves, as a tap on the CN's interface sees them
        frames = []
        for _ in range(2):  # each record's view is into one reused buffer: keep a copy
            f = tap.recv(2.0)
            frames.append((f.data.tobytes(), f.t_ns, f.outgoing))
        eth = [f[0] for f in frames]
        assert eth[0][:14] == MAC_SOC + node_mac(240) + b"\x88\xab" and len(eth[0]) == ETH_MIN_FRAME
        assert eth[1][:14] == node_mac(1) + node_mac(240) + b"\x88\xab" and eth[1][14:] == preq
        assert [f[1] for f in frames] == [soc.t_ns, unicast.t_ns]
        assert not any(f[2] for f in frames)
    finally:
        sender.stdin.close()
        sender.wait(10)
        tap.close()
    assert sender.returncode == 0


@pytest.mark.parametrize("segment", [{"nodes": (240, 1)}], indirect=True)
def test_socket_joins_the_groups_on_its_interface_with_a_large_buffer(segment):
    cn = raw(segment, 1, groups=(Group.SOC, Group.SOA))
    out = subprocess.run(
        ["ip", "-n", segment.netns_name(1), "maddress", "show", "dev", "epl0"],
        check=True, capture_output=True, text=True,
    ).stdout
    assert "link  01:11:1e:00:00:01" in out and "link  01:11:1e:00:00:03" in out
    assert "01:11:1e:00:00:02" not in out
    assert cn.mac == node_mac(1)
    # frames arrive in a TPACKET_V2 ring of 4 MiB (2 s of a 1 ms cycle's frames)
    assert cn._ring.frames * RING_FRAME >= 4 << 20
    cn.close()
    with pytest.raises(ValueError, match="closed"):
        cn.recv(0)


@pytest.mark.parametrize("segment", [{"nodes": (240, 1)}], indirect=True)
def test_a_node_does_not_hear_itself_but_its_tap_does(segment):
    mn, cn = raw(segment, 240), raw(segment, 1)
    with segment.inside(1):
        tap = RawCapture("epl0")
    with tap:
        cn.send(bytes([0x04, 0xFF, 0x01, 0x00]), Group.PRES)
        assert mn.recv(2.0) is not None
        mine = tap.recv(2.0)
        assert mine is not None and mine.outgoing and mine.data[:6].tobytes() == MAC_PRES
        assert cn.recv(0) is None  # its copy would have been queued during send()
        assert cn.counters.recv_frames == 0


@pytest.mark.parametrize("segment", [{"nodes": (240, 1, 2)}], indirect=True)
def test_flooded_unicast_for_another_mac_is_dropped_as_a_nic_would(segment):
    mn, a, b = raw(segment, 240), raw(segment, 1), raw(segment, 2)
    # node 2 has sent nothing yet, so the bridge floods the PReq to every port
    mn.send(bytes([0x03, 0x02, 0xF0]), 2)
    mn.send(SENTINEL, Group.SOA)
    assert b.recv(2.0).tobytes()[:3] == bytes([0x03, 0x02, 0xF0])
    assert a.recv(2.0).tobytes().startswith(SENTINEL)
    assert a.counters.dropped_not_ours == 1 and a.counters.recv_frames == 1


@pytest.mark.parametrize("segment", [{"nodes": (240, 1), "pres_to": None}], indirect=True)
def test_only_joined_groups_are_received(segment):
    mn, cn = raw(segment, 240), raw(segment, 1, groups=(Group.SOC,))
    mn.send(bytes([0x04, 0xFF, 0xF0]), Group.PRES)
    mn.send(bytes([0x06, 0xFF, 0xF0]), Group.ASND)
    mn.send(bytes([0x06, 0xFF, 0xF0, 0x01]), Group.BROADCAST)  # broadcast needs no joining
    mn.send(SOC, Group.SOC)
    first, second = cn.recv(2.0).tobytes(), cn.recv(2.0).tobytes()
    assert first.startswith(bytes([0x06, 0xFF, 0xF0, 0x01])) and second.startswith(SOC)
    assert cn.counters.dropped_not_ours == 2


@pytest.mark.parametrize("segment", [{"nodes": (240, 1)}], indirect=True)
def test_frames_shorter_than_the_basic_header_are_counted_and_dropped(segment):
    cn = raw(segment, 1)
    with segment.inside(240):
        inject = socket.socket(socket.AF_PACKET, socket.SOCK_RAW)
    with inject:
        inject.bind(("epl0", 0))
        header = MAC_SOC + node_mac(240) + b"\x88\xab"
        inject.send(header + b"\x01\xff")  # 2 POWERLINK octets: a veth does not pad
        inject.send(header)  # none at all
        inject.send(header + SENTINEL)
    r = cn.recv(2.0)
    assert r is not None and r.tobytes() == SENTINEL
    assert cn.counters.dropped_short == 2 and cn.counters.recv_frames == 1


@pytest.mark.parametrize("segment", [{"nodes": (240, 1)}], indirect=True)
def test_a_frame_larger_than_a_ring_slot_is_counted_and_dropped(segment):
    """Jumbo frames (a link with a large MTU) do not fit a 2 KiB slot: counted, never handed
    out in part; the capture's ring counts them the same way."""
    mtu = 3 * RING_FRAME
    for h in segment.hosts.values():
        subprocess.run(["ip", "-n", segment.bridge_netns, "link", "set", h.port, "mtu", str(mtu)],
                       check=True)
        subprocess.run(["ip", "-n", h.netns, "link", "set", h.ifname, "mtu", str(mtu)], check=True)
    cn = raw(segment, 1)
    with segment.inside(1):
        tap = RawCapture("epl0")
    with segment.inside(240):
        inject = socket.socket(socket.AF_PACKET, socket.SOCK_RAW)
    with inject, tap:
        inject.bind(("epl0", 0))
        header = MAC_SOC + node_mac(240) + b"\x88\xab"
        inject.send(header + SOC + bytes(2 * RING_FRAME))
        inject.send(header + SENTINEL)
        r = cn.recv(2.0)
        assert r is not None and r.tobytes()[:len(SENTINEL)] == SENTINEL
        assert cn.counters.dropped_oversize == 1 and cn.counters.recv_frames == 1
        c = tap.recv(2.0)
        assert c is not None and c.data[14:14 + len(SENTINEL)].tobytes() == SENTINEL
        assert tap.dropped_oversize == 1


@pytest.mark.parametrize("segment", [{"nodes": (240, 1)}], indirect=True)
def test_mac_outside_the_scheme_is_learned_from_the_source_octet(segment):
    odd = bytes.fromhex("020000abcd01")
    subprocess.run(
        ["ip", "-n", segment.netns_name(1), "link", "set", "epl0", "address", odd.hex(":")],
        check=True,
    )
    mn, cn = raw(segment, 240), raw(segment, 1)
    assert cn.mac == odd and mn.mac_of(1) == node_mac(1)
    cn.send(bytes([0x06, 0xFF, 0x01, 0x01]), Group.ASND)  # an IdentResponse-like ASnd from CN 1
    r = mn.recv(2.0)
    assert r.src_addr == odd and r.src_node == 1 and mn.mac_of(1) == odd
    mn.send(bytes([0x03, 0x01, 0xF0]), 1)  # now reaches the real MAC
    assert cn.recv(2.0).tobytes()[:3] == bytes([0x03, 0x01, 0xF0])


@pytest.mark.parametrize("segment", [{"nodes": (240, 1, 2)}], indirect=True)
def test_segment_capture_sees_each_frame_once_with_its_port(segment):
    mn, a, b = raw(segment, 240), raw(segment, 1), raw(segment, 2)
    with segment.capture() as cap:
        mn.send(SOC, Group.SOC)
        mn.send(bytes([0x03, 0x01, 0xF0]), 1)
        a.send(bytes([0x04, 0xFF, 0x01]), Group.PRES)
        b.send(bytes([0x04, 0xFF, 0x02]), Group.PRES)
        seen = []
        for _ in range(4):
            c = cap.recv(2.0)
            seen.append((c.ifname, c.data[14:17].hex(), c.t_ns))
        assert cap.recv(0.05) is None
    assert [s[:2] for s in seen] == [
        ("n240", "01fff0"),
        ("n240", "0301f0"),
        ("n1", "04ff01"),
        ("n2", "04ff02"),
    ]
    stamps = [s[2] for s in seen]
    assert stamps == sorted(stamps)
    # and the kernel's filter let only those four into the ring: not the copies leaving the
    # other ports (each frame is flooded to two), nor the one for the bridge's own interface
    assert cap.ring_stats() == (4, 0)


@pytest.mark.parametrize("segment", [{"nodes": (240, 1, 2, 3)}], indirect=True)
def test_a_cn_slot_filter_wakes_the_cn_only_for_its_own_frames(segment):
    from epl.transport.raw import cn_slot_filter

    mn, other = raw(segment, 240), raw(segment, 3)
    cn = raw(segment, 2, kernel_filter=cn_slot_filter(2))

    def soa(target: int) -> bytes:  # MType, Dst, Src, NMTStatus, flags1, flags2, SvcId, target
        return bytes([0x05, 0xFF, 0xF0, 0xFD, 0, 0, 1, target, 0x20])

    ours = [SOC, bytes([0x03, 0x02, 0xF0, 0xFD, 0, 0, 0, 0, 0, 0]), soa(2),
            bytes([0x06, 0x02, 0xF0, 0x01]), bytes([0x06, 0xFF, 0xF0, 0x02])]
    theirs = [bytes([0x03, 0x03, 0xF0, 0xFD]), soa(3), soa(0),
              bytes([0x06, 0x03, 0xF0, 0x01]), bytes([0x06, 0xF0, 0x03, 0x01])]
    other.send(bytes([0x04, 0xFF, 0x03, 0xFD]), Group.PRES)  # another CN's PRes: dropped
    other.send(theirs[-1], 240)
    for f in (ours[0], theirs[0], ours[1], theirs[1], ours[2], theirs[2], theirs[3], ours[3]):
        mn.send(f, Group.SOC if f is SOC else (2 if f[1] == 2 else 3 if f[1] == 3 else Group.SOA))
    mn.send(ours[4], Group.ASND)
    got = []
    while (rx := cn.recv(1.0)) is not None:
        got.append(rx.frame.tobytes())
    assert [g[:len(f)] for g, f in zip(got, ours)] == ours and len(got) == len(ours)
    # the MN, unfiltered, heard the other CN's PRes and its ASnd
    heard = []
    while (rx := mn.recv(0.2)) is not None:
        heard.append(rx.frame[0])
    assert 0x04 in heard and 0x06 in heard


@pytest.mark.parametrize("segment", [{"nodes": (240, 1)}], indirect=True)
def test_a_deferred_soc_never_wakes_the_cn_but_is_read_first(segment):
    import select

    from epl.transport.raw import SOC_ONLY_FILTER, cn_slot_filter

    mn = raw(segment, 240)
    cn = raw(segment, 1, kernel_filter=cn_slot_filter(1, soc=False),
             deferred_filter=SOC_ONLY_FILTER)
    mn.send(SOC, Group.SOC)
    assert select.select((cn.fileno(),), (), (), 0.3)[0] == []  # queued, but no wake-up
    rx = cn.recv(0.05)  # a wait that ends reads the deferred queue once more
    assert rx is not None and rx.frame.tobytes().startswith(SOC)
    preq = bytes([0x03, 0x01, 0xF0, 0xFD])
    mn.send(SOC, Group.SOC)
    mn.send(preq, 1)
    assert select.select((cn.fileno(),), (), (), 2.0)[0]  # the PReq wakes it
    first, second = cn.recv(0).frame.tobytes(), cn.recv(0).frame.tobytes()
    assert first.startswith(SOC) and second.startswith(preq)  # the cycle's order
    assert cn.recv(0) is None
    cn.close()


@pytest.mark.parametrize("segment", [{"nodes": (240, 1, 2)},
                                     {"nodes": (240, 1, 2), "pres_to": None}],
                         indirect=True, ids=["pres_to_mn", "hub"])
def test_the_bridge_forwards_a_pres_to_the_mn_only_unless_it_is_a_hub(segment):
    """Segment(pres_to=...): a CN's PRes reaches the MN's port and no other CN's (each CN drops
    them anyway, and every flooded copy cost the sender); as a hub every port gets it. The
    bridge's capture sees it either way."""
    hub = segment.pres_to is None
    mn, a, b = raw(segment, 240), raw(segment, 1, groups=tuple(Group)), raw(segment, 2)
    with segment.capture() as cap:
        b.send(bytes([0x04, 0xFF, 0x02, 0xFD]), Group.PRES)
        mn.send(SENTINEL, Group.SOA)  # flooded to every CN port: a's end of the wait
        got = mn.recv(2.0)
        assert got is not None and got.frame[:3].tobytes() == bytes([0x04, 0xFF, 0x02])
        first = a.recv(2.0).tobytes()
        assert first.startswith(bytes([0x04, 0xFF, 0x02]) if hub else SENTINEL)
        seen = [cap.recv(2.0) for _ in range(2)]
    assert [(c.ifname, c.data[14]) for c in seen] == [("n2", 0x04), ("n240", 0x05)]
