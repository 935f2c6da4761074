"""Find the POWERLINK frame inside each captured record, for all records at once.

Two transports carry POWERLINK (DS 301 §4.6.1.1 and §5.1.2): raw Ethernet with EtherType 0x88AB,
and POWERLINK/UDP, port 3819 (either side, as Wireshark's dissector binds it). Link types:
Ethernet (1, one optional 802.1Q/802.1ad tag), Linux cooked capture SLL (113) and SLL2 (276),
raw IPv4 (101, 228) and BSD loopback (0). Everything else is counted as "other", not decoded.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from epltools.analysis.capture import Capture
from epl.constants import ETHERTYPE_EPL, UDP_PORT_EPL

LINKTYPE_NULL = 0
LINKTYPE_ETHERNET = 1
LINKTYPE_RAW = 101
LINKTYPE_LINUX_SLL = 113
LINKTYPE_IPV4 = 228
LINKTYPE_LINUX_SLL2 = 276
ETHERTYPE_IPV4 = 0x0800
_VLAN_TAGS = (0x8100, 0x88A8)

#: transport of each record (a copy: the same POWERLINK/UDP frame sent to a further member)
KIND_OTHER, KIND_ETHERNET, KIND_UDP, KIND_COPY = 0, 1, 2, 3


@dataclass(frozen=True, slots=True)
class Located:
    """Where each record's POWERLINK frame is (offset into the file buffer, length)."""

    kind: np.ndarray  # int8: KIND_*
    off: np.ndarray  # int64, valid where kind != KIND_OTHER
    length: np.ndarray  # int64, octets from MessageType to the end (padding included)
    #: why the others are not POWERLINK: description -> count
    other: dict[str, int]
    #: POWERLINK/UDP datagrams that repeat one frame to further members (counted once)
    udp_copies: int = 0


class _Bytes:
    """Bounds-checked gathers relative to each record's start: 0 beyond the captured end."""

    def __init__(self, cap: Capture, sel: np.ndarray) -> None:
        self.buf = cap.buf
        self.base = cap.data_off[sel]
        self.caplen = cap.caplen[sel]

    def u8(self, at: np.ndarray | int) -> np.ndarray:
        at = np.broadcast_to(np.asarray(at, dtype=np.int64), self.base.shape)
        ok = (at >= 0) & (at < self.caplen)
        v = self.buf[np.where(ok, self.base + at, 0)]
        return np.where(ok, v, 0).astype(np.int64)

    def be16(self, at: np.ndarray | int) -> np.ndarray:
        return self.u8(at) << 8 | self.u8(np.asarray(at) + 1)


def locate(cap: Capture) -> Located:
    n = len(cap)
    kind = np.zeros(n, dtype=np.int8)
    off = np.zeros(n, dtype=np.int64)
    length = np.zeros(n, dtype=np.int64)
    other: dict[str, int] = {}

    # per link type: where the network layer starts and which protocol it is
    l3 = np.full(n, -1, dtype=np.int64)
    proto = np.zeros(n, dtype=np.int64)
    for lt in np.unique(cap.linktype):
        sel = np.flatnonzero(cap.linktype == lt)
        b = _Bytes(cap, sel)
        if lt == LINKTYPE_ETHERNET:
            et = b.be16(12)
            tagged = np.isin(et, _VLAN_TAGS)
            start = np.where(tagged, 18, 14)
            p = np.where(tagged, b.be16(16), et)
            ok = b.caplen >= start
        elif lt == LINKTYPE_LINUX_SLL:
            start, p, ok = np.full(len(sel), 16), b.be16(14), b.caplen >= 16
        elif lt == LINKTYPE_LINUX_SLL2:
            start, p, ok = np.full(len(sel), 20), b.be16(0), b.caplen >= 20
        elif lt in (LINKTYPE_RAW, LINKTYPE_IPV4):
            start = np.zeros(len(sel), dtype=np.int64)
            p = np.where(b.u8(0) >> 4 == 4, ETHERTYPE_IPV4, -1)
            ok = b.caplen >= 1
        elif lt == LINKTYPE_NULL:  # 4-octet address family in the writer's byte order
            fam = b.u8(0) | b.u8(3)
            start, p = np.full(len(sel), 4), np.where(fam == 2, ETHERTYPE_IPV4, -1)
            ok = b.caplen >= 4
        else:
            other[f"link type {int(lt)}"] = len(sel)
            continue
        l3[sel] = np.where(ok, start, -1)
        proto[sel] = np.where(ok, p, -1)

    # raw POWERLINK
    eth = np.flatnonzero((l3 >= 0) & (proto == ETHERTYPE_EPL))
    kind[eth] = KIND_ETHERNET
    off[eth] = cap.data_off[eth] + l3[eth]
    length[eth] = cap.caplen[eth] - l3[eth]

    # POWERLINK/UDP over IPv4 (first fragments only; later fragments carry no UDP header)
    ip = np.flatnonzero((l3 >= 0) & (proto == ETHERTYPE_IPV4))
    udp_ok = np.zeros(0, dtype=bool)
    if len(ip):
        b = _Bytes(cap, ip)
        s = l3[ip]
        v_ihl = b.u8(s)
        ihl = (v_ihl & 0x0F) * 4
        frag = b.be16(s + 6) & 0x3FFF
        u = s + ihl
        sport, dport, ulen = b.be16(u), b.be16(u + 2), b.be16(u + 4)
        udp_ok = ((v_ihl >> 4 == 4) & (ihl >= 20) & (b.u8(s + 9) == 17) & (frag == 0)
                  & ((sport == UDP_PORT_EPL) | (dport == UDP_PORT_EPL))
                  & (b.caplen >= u + 8) & (ulen >= 8))
        sel = ip[udp_ok]
        kind[sel] = KIND_UDP
        off[sel] = cap.data_off[sel] + u[udp_ok] + 8
        length[sel] = np.minimum(ulen[udp_ok] - 8, cap.caplen[sel] - u[udp_ok] - 8)
        copies = _fanout_copies(cap, sel, cap.data_off[sel] + s[udp_ok], off[sel], length[sel])
        kind[copies] = KIND_COPY
        if (~udp_ok).any():
            other["IPv4, not POWERLINK/UDP"] = int(np.count_nonzero(~udp_ok))

    rest = (l3 >= 0) & (proto != ETHERTYPE_EPL) & (proto != ETHERTYPE_IPV4)
    if rest.any():
        vals, counts = np.unique(proto[rest], return_counts=True)
        for v, c in zip(vals, counts):
            name = f"EtherType 0x{int(v):04X}" if v >= 0 else "not IPv4"
            other[name] = other.get(name, 0) + int(c)
    short = int(np.count_nonzero(np.isin(cap.linktype, _KNOWN) & (l3 < 0)))
    if short:
        other["shorter than the link header"] = short
    return Located(kind, off, length, other, int(np.count_nonzero(kind == KIND_COPY)))


#: POWERLINK/UDP has no multicast: a sender sends one datagram per member of the group, back
#: to back; copies of one frame closer than this are one frame of the segment
FANOUT_WINDOW_NS = 1_000_000


def _fanout_copies(cap: Capture, sel: np.ndarray, ip_off: np.ndarray, off: np.ndarray,
                   length: np.ndarray) -> np.ndarray:
    """The records of ``sel`` that repeat the frame the same sender (IPv4 address and port)
    sent just before to another member: the same POWERLINK octets to a new destination."""
    raw, out = cap.raw, []
    last: dict[bytes, tuple[int, bytes, set[bytes]]] = {}
    for k in np.argsort(cap.t_ns[sel], kind="stable").tolist():
        i, ip = int(sel[k]), int(ip_off[k])
        sender = raw[ip + 12:ip + 16] + raw[ip + 20:ip + 22]  # source address, source port
        dst = raw[ip + 16:ip + 20]
        frame = raw[int(off[k]):int(off[k]) + int(length[k])]
        t = int(cap.t_ns[i])
        prev = last.get(sender)
        if prev and t - prev[0] < FANOUT_WINDOW_NS and prev[1] == frame and dst not in prev[2]:
            prev[2].add(dst)
            out.append(i)
        else:
            last[sender] = (t, frame, {dst})
    return np.asarray(out, dtype=np.int64)


_KNOWN = np.array([LINKTYPE_NULL, LINKTYPE_ETHERNET, LINKTYPE_RAW, LINKTYPE_LINUX_SLL,
                   LINKTYPE_IPV4, LINKTYPE_LINUX_SLL2])
