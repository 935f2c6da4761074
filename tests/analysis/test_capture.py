"""pcap / pcapng reading: byte orders, resolutions, several interfaces, damaged files."""
from __future__ import annotations

import struct

import numpy as np
import pytest

from epltools.analysis import CaptureError, NoPowerlinkError, analyse, synth
from epltools.analysis.capture import read_capture
from epltools.analysis.link import LINKTYPE_ETHERNET, LINKTYPE_LINUX_SLL, KIND_UDP, locate

T0 = 1_700_000_000_123_456_789


def _records(path) -> list[tuple[int, bytes]]:
    raw = path.read_bytes()
    out, pos = [], 24
    while pos < len(raw):
        s, ns, incl, _ = struct.unpack_from("<IIII", raw, pos)
        out.append((s * 1_000_000_000 + ns, raw[pos + 16:pos + 16 + incl]))
        pos += 16 + incl
    return out


@pytest.fixture
def small(tmp_path):
    path = tmp_path / "small.pcap"
    synth.write_capture(path, synth.cell_timing(20, t0_ns=T0))
    return path


def test_pcap_big_endian_and_microseconds(tmp_path, small):
    recs = _records(small)
    be = tmp_path / "be.pcap"
    us = tmp_path / "us.pcap"
    be.write_bytes(struct.pack(">IHHiIII", 0xA1B23C4D, 2, 4, 0, 0, 65535, 1) + b"".join(
        struct.pack(">IIII", t // 10**9, t % 10**9, len(d), len(d)) + d for t, d in recs))
    us.write_bytes(struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1) + b"".join(
        struct.pack("<IIII", t // 10**9, t % 10**9 // 1000, len(d), len(d)) + d
        for t, d in recs))
    ref = read_capture(small)
    got_be, got_us = read_capture(be), read_capture(us)
    assert ref.t_ns.tolist() == [t for t, _ in recs] == got_be.t_ns.tolist()
    assert got_us.t_ns.tolist() == [t // 1000 * 1000 for t, _ in recs]
    assert [bytes(got_be.raw[o:o + n]) for o, n in zip(got_be.data_off, got_be.caplen)] == [
        d for _, d in recs]
    assert analyse(be).to_json()["jitter_us"] == analyse(small).to_json()["jitter_us"]


def _block(btype: int, body: bytes) -> bytes:
    body += bytes(-len(body) % 4)
    n = 12 + len(body)
    return struct.pack("<II", btype, n) + body + struct.pack("<I", n)


def _opt(code: int, value: bytes) -> bytes:
    return struct.pack("<HH", code, len(value)) + value + bytes(-len(value) % 4)


def test_pcapng_two_interfaces_and_resolutions(tmp_path, small):
    """Interface 0: Ethernet, default µs; interface 1: SLL, 2^-20 s ticks and a time offset."""
    recs = _records(small)
    shb = _block(0x0A0D0D0A, struct.pack("<IHHq", 0x1A2B3C4D, 1, 0, -1))
    idb0 = _block(1, struct.pack("<HHI", LINKTYPE_ETHERNET, 0, 0))
    idb1 = _block(1, struct.pack("<HHI", LINKTYPE_LINUX_SLL, 0, 0)
                  + _opt(9, bytes([0x80 | 20])) + _opt(14, struct.pack("<q", 100)) + _opt(0, b""))
    parts, want_t, want_lt = [shb, idb0, idb1], [], []
    for i, (t, eth) in enumerate(recs):
        if i % 2:
            sll = struct.pack(">HHH8sH", 0, 1, 6, eth[6:12] + b"\0\0", 0x88AB) + eth[14:]
            ticks = ((t - 100 * 10**9) << 20) // 10**9
            data, iface = sll, 1
            want_t.append((ticks * 10**9 >> 20) + 100 * 10**9)
            want_lt.append(LINKTYPE_LINUX_SLL)
        else:
            ticks, data, iface = t // 1000, eth, 0
            want_t.append(ticks * 1000)
            want_lt.append(LINKTYPE_ETHERNET)
        parts.append(_block(6, struct.pack("<IIIII", iface, ticks >> 32, ticks & 0xFFFFFFFF,
                                           len(data), len(data)) + data))
    parts.append(_block(5, b"statistics block, skipped"))
    path = tmp_path / "two.pcapng"
    path.write_bytes(b"".join(parts))
    cap = read_capture(path)
    assert cap.format == "pcapng" and cap.truncated == 0
    assert cap.t_ns.tolist() == want_t
    assert cap.linktype.tolist() == want_lt
    j = analyse(path).to_json()
    assert j["frames_by_type"] == analyse(small).to_json()["frames_by_type"]
    assert j["linktypes"] == [LINKTYPE_ETHERNET, LINKTYPE_LINUX_SLL]


def test_truncated_file_keeps_whole_records(tmp_path, small):
    raw = small.read_bytes()
    cut = tmp_path / "cut.pcap"
    cut.write_bytes(raw[:-30])
    full, part = read_capture(small), read_capture(cut)
    assert len(part) == len(full) - 1 and part.truncated == 1
    assert analyse(cut).to_json()["truncated_records"] == 1


@pytest.mark.parametrize("content,message", [
    (b"", "fewer than 4 octets"),
    (b"hello, not a capture at all....", "not a pcap or pcapng file"),
    (b"\n\r\r\n" + bytes(20), "byte-order magic"),
])
def test_not_a_capture(tmp_path, content, message):
    path = tmp_path / "bad.pcap"
    path.write_bytes(content)
    with pytest.raises(CaptureError, match=message):
        analyse(path)


def test_no_powerlink_frames(tmp_path):
    arp = b"\xff" * 6 + bytes(6) + b"\x08\x06" + bytes(46)
    path = tmp_path / "arp.pcap"
    path.write_bytes(struct.pack("<IHHiIII", 0xA1B23C4D, 2, 4, 0, 0, 65535, 1)
                     + (struct.pack("<IIII", 1, 0, len(arp), len(arp)) + arp) * 3)
    with pytest.raises(NoPowerlinkError, match="no POWERLINK frames in 3 records"):
        analyse(path)


def test_udp_other_ports_and_fragments_are_not_powerlink(tmp_path):
    tm = synth.cell_timing(5)
    recs = []
    for w in synth.wire_frames(tm):
        recs.append((w.t_ns, synth.encapsulate(w, "udp", LINKTYPE_ETHERNET)))
    eth = bytearray(recs[0][1])
    struct.pack_into(">HH", eth, 34, 5000, 5001)  # another UDP port
    frag = bytearray(recs[0][1])
    struct.pack_into(">H", frag, 20, 0x2000)  # more fragments follow
    path = tmp_path / "udp.pcap"
    all_recs = recs + [(recs[0][0] + 1, bytes(eth)), (recs[0][0] + 2, bytes(frag))]
    path.write_bytes(struct.pack("<IHHiIII", 0xA1B23C4D, 2, 4, 0, 0, 65535, 1) + b"".join(
        struct.pack("<IIII", t // 10**9, t % 10**9, len(d), len(d)) + d for t, d in all_recs))
    cap = read_capture(path)
    loc = locate(cap)
    assert np.count_nonzero(loc.kind == KIND_UDP) == len(recs)
    assert loc.other == {"IPv4, not POWERLINK/UDP": 2}
