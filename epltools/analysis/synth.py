"""Synthetic POWERLINK captures with known timing, for the tests and the benchmark.

A `CellTiming` holds every time of a capture as arrays (SoC per cycle, PReq and PRes per CN and
cycle, SoA per cycle, ASnd frames); `cell_timing()` fills it for the cell's layout with seeded
random jitter and latencies, skipped grid slots and missing PRes; `write_capture()` encodes the
frames with the project's codec and writes them as pcap or pcapng over raw Ethernet,
POWERLINK/UDP, or Linux cooked capture. The analysis must give back exactly these figures.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from epl import frames as F
from epltools.analysis.link import LINKTYPE_ETHERNET, LINKTYPE_LINUX_SLL, LINKTYPE_LINUX_SLL2
from epl.constants import (ETH_MIN_FRAME, ETHERTYPE_EPL, MAC_ASND, MAC_PRES, MAC_SOA, MAC_SOC,
                           NODE_MN, UDP_PORT_EPL, NMTCommandId, NMTState, RequestedServiceId)

MISSING = -1  # in pres_latency_ns: the CN does not answer that PReq


@dataclass
class CellTiming:
    """Every frame time of a synthetic capture (ns since the epoch)."""

    nodes: tuple[int, ...]
    cycle_ns: int
    slots: np.ndarray  # (K,) grid slot of each SoC: gaps are skipped cycles
    soc_ns: np.ndarray  # (K,)
    preq_ns: np.ndarray  # (N, K)
    pres_latency_ns: np.ndarray  # (N, K); MISSING where the CN stays silent
    soa_ns: np.ndarray  # (K,)
    cn_state: np.ndarray  # (N, K) NMTStatus in each PRes
    mn_state: np.ndarray  # (K,) NMTStatus in each SoA
    #: asynchronous frames: (t_ns, frame) — StatusResponses, NMT commands ...
    asnd: list[tuple[int, F.Frame]] = field(default_factory=list)
    #: raw POWERLINK frames (from MessageType on) that need not decode: (t_ns, src, bytes)
    extra: list[tuple[int, int, bytes]] = field(default_factory=list)
    #: whole link-layer frames that are not POWERLINK (Ethernet link type only)
    foreign: list[tuple[int, bytes]] = field(default_factory=list)


def cell_timing(cycles: int, *, cycle_ns: int = 1_000_000, nodes: tuple[int, ...] = (1, 2, 3),
                seed: int = 1, jitter_ns: int = 20_000, skip_slots: tuple[int, ...] = (),
                latency_ns: tuple[int, int] = (15_000, 60_000), missing: float = 0.0,
                states: tuple[tuple[int, int], ...] = ((0, NMTState.OPERATIONAL),),
                status_every: int = 0, t0_ns: int = 1_700_000_000_000_000_000) -> CellTiming:
    """The cell's traffic: SoC, a PReq/PRes per CN, SoA, at jittered grid times.

    ``states``: (cycle, NMT state) steps applied to every CN and the MN; an NMT command from the
    MN precedes each step in the asynchronous phase of the cycle before. ``status_every``: a
    StatusResponse from one CN (in turn) every that many cycles.
    """
    rng = np.random.default_rng(seed)
    skip = set(skip_slots)
    slots = np.array([s for s in range(cycles + len(skip)) if s not in skip][:cycles],
                     dtype=np.int64)
    jitter = rng.integers(-jitter_ns, jitter_ns + 1, size=cycles) if jitter_ns else 0
    soc = t0_ns + slots * cycle_ns + jitter
    n = len(nodes)
    slot_ns = (latency_ns[1] + 20_000)
    preq = soc[None, :] + 10_000 + np.arange(n)[:, None] * slot_ns
    lat = rng.integers(latency_ns[0], latency_ns[1] + 1, size=(n, cycles))
    if missing:
        lat[rng.random((n, cycles)) < missing] = MISSING
    soa = soc + 10_000 + n * slot_ns + rng.integers(0, 5_000, size=cycles)
    code = np.zeros(cycles, dtype=np.int64)
    for c, st in sorted(states):
        code[c:] = int(st)
    cn_state = np.broadcast_to(code, (n, cycles)).copy()
    timing = CellTiming(tuple(nodes), cycle_ns, slots, soc, preq, lat, soa, cn_state,
                        code.copy())
    cmd_of = {int(NMTState.READY_TO_OPERATE): NMTCommandId.NMT_ENABLE_READY_TO_OPERATE,
              int(NMTState.OPERATIONAL): NMTCommandId.NMT_START_NODE,
              int(NMTState.PRE_OPERATIONAL_2): NMTCommandId.NMT_ENTER_PRE_OPERATIONAL_2}
    for c, st in sorted(states):
        if 1 <= c < cycles and int(st) in cmd_of:
            timing.asnd.append((int(soa[c - 1]) + 30_000,
                                F.NMTCommand(255, NODE_MN, cmd_of[int(st)])))
    if status_every:
        for i, k in enumerate(range(status_every // 2, cycles, status_every)):
            node = nodes[i % n]
            timing.asnd.append((int(soa[k]) + 20_000 + 13 * i % 7_000,
                                F.StatusResponse(node, nmt_status=int(cn_state[i % n, k]))))
    return timing


@dataclass(frozen=True, slots=True)
class Wire:
    """One POWERLINK frame as sent: time, sender, receiver, the frame's bytes."""

    t_ns: int
    src: int
    dst: int
    kind: int  # MessageType
    data: bytes


def wire_frames(tm: CellTiming) -> list[Wire]:
    """All frames of the timing, in time order, encoded with the codec."""
    out: list[Wire] = []
    preq_b = {n: F.encode(F.PReq(n, pdo_version=0x10, payload=bytes(8))) for n in tm.nodes}
    pres_b: dict[tuple[int, int], bytes] = {}
    soa_b: dict[int, bytes] = {}
    soc_t, soa_t = tm.soc_ns.tolist(), tm.soa_ns.tolist()
    preq_t, lat = tm.preq_ns.tolist(), tm.pres_latency_ns.tolist()
    cn_state, mn_state = tm.cn_state.tolist(), tm.mn_state.tolist()
    t_first = soc_t[0] if soc_t else 0
    for k, ts in enumerate(soc_t):
        out.append(Wire(ts, NODE_MN, 255, 1, F.encode(
            F.SoC(net_time=ts, relative_time=(ts - t_first) // 1000))))
        for i, n in enumerate(tm.nodes):
            tq = preq_t[i][k]
            out.append(Wire(tq, NODE_MN, n, 3, preq_b[n]))
            if lat[i][k] != MISSING:
                key = (n, cn_state[i][k])
                b = pres_b.get(key)
                if b is None:
                    b = pres_b[key] = F.encode(F.PRes(n, nmt_status=key[1], pdo_version=0x10,
                                                      rd=key[1] == NMTState.OPERATIONAL,
                                                      payload=bytes(8)))
                out.append(Wire(tq + lat[i][k], n, 255, 4, b))
        st = mn_state[k]
        b = soa_b.get(st)
        if b is None:
            b = soa_b[st] = F.encode(F.SoA(nmt_status=st,
                                           requested_service_id=RequestedServiceId.NO_SERVICE))
        out.append(Wire(soa_t[k], NODE_MN, 255, 5, b))
    for t, fr in tm.asnd:
        out.append(Wire(t, fr.src, fr.dst, 6, F.encode(fr)))
    for t, src, data in tm.extra:
        out.append(Wire(t, src, 255, data[0] & 0x7F if data else 0, data))
    out.sort(key=lambda w: w.t_ns)
    return out


def _pad(data: bytes) -> bytes:
    return data + bytes(max(0, ETH_MIN_FRAME - 14 - len(data)))


def _mac(node: int) -> bytes:
    return bytes((0x02, 0, 0, 0, 0, node & 0xFF))


_DST_MAC = {1: MAC_SOC, 4: MAC_PRES, 5: MAC_SOA, 6: MAC_ASND}


def _ethernet(w: Wire, ethertype: int, payload: bytes) -> bytes:
    dst = _DST_MAC.get(w.kind) or _mac(w.dst)
    frame = dst + _mac(w.src) + struct.pack(">H", ethertype) + payload
    return frame + bytes(max(0, ETH_MIN_FRAME - len(frame)))


def _ipv4_udp(w: Wire) -> bytes:
    udp = struct.pack(">HHHH", UDP_PORT_EPL, UDP_PORT_EPL, 8 + len(w.data), 0) + w.data
    dst = b"\xff\xff\xff\xff" if w.dst == 255 else bytes((192, 168, 100, w.dst))
    hdr = bytearray(struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0x4000, 64, 17, 0,
                                bytes((192, 168, 100, w.src)), dst))
    s = sum(struct.unpack(">10H", hdr))
    s = (s & 0xFFFF) + (s >> 16)
    struct.pack_into(">H", hdr, 10, ~((s & 0xFFFF) + (s >> 16)) & 0xFFFF)
    return bytes(hdr) + udp


def encapsulate(w: Wire, transport: str, linktype: int) -> bytes:
    """The captured bytes of one frame: transport "eth" (0x88AB) or "udp" (IPv4/UDP 3819)."""
    if transport == "eth":
        proto, payload = ETHERTYPE_EPL, w.data
    elif transport == "udp":
        # padded as on Ethernet: Wireshark's dissector reads a SoA's fields past octet 9
        proto, payload = 0x0800, _ipv4_udp(replace(w, data=_pad(w.data)))
    else:
        raise ValueError(f"transport {transport!r} is not 'eth' or 'udp'")
    if linktype == LINKTYPE_ETHERNET:
        return _ethernet(w, proto, payload)
    if transport == "eth":
        payload = _pad(payload)
    if linktype == LINKTYPE_LINUX_SLL:  # packet type 4 = sent by us, ARPHRD 772 = loopback
        return struct.pack(">HHH8sH", 4, 772, 6, _mac(w.src) + b"\0\0", proto) + payload
    if linktype == LINKTYPE_LINUX_SLL2:
        return struct.pack(">HHIHBB8s", proto, 0, 1, 772, 4, 6, _mac(w.src) + b"\0\0") + payload
    raise ValueError(f"link type {linktype} is not synthesised")


def write_capture(path: str | Path, tm: CellTiming, *, transport: str = "eth",
                  linktype: int = LINKTYPE_ETHERNET, fmt: str = "pcap") -> int:
    """Write the timing as a capture file; returns the number of records."""
    recs = [(w.t_ns, encapsulate(w, transport, linktype)) for w in wire_frames(tm)]
    if tm.foreign:
        recs += tm.foreign
        recs.sort(key=lambda r: r[0])
    with open(path, "wb") as f:
        if fmt == "pcap":
            _write_pcap(f, recs, linktype)
        elif fmt == "pcapng":
            _write_pcapng(f, recs, linktype)
        else:
            raise ValueError(f"format {fmt!r} is not 'pcap' or 'pcapng'")
    return len(recs)


def _write_pcap(f, recs: list[tuple[int, bytes]], linktype: int) -> None:
    rec = struct.Struct("<IIII")
    parts = [struct.pack("<IHHiIII", 0xA1B23C4D, 2, 4, 0, 0, 65535, linktype)]
    for t, data in recs:
        s, ns = divmod(t, 1_000_000_000)
        parts += (rec.pack(s, ns, len(data), len(data)), data)
    f.write(b"".join(parts))


def _write_pcapng(f, recs: list[tuple[int, bytes]], linktype: int) -> None:
    shb = struct.pack("<IIIHHq", 0x0A0D0D0A, 28, 0x1A2B3C4D, 1, 0, -1) + struct.pack("<I", 28)
    opts = struct.pack("<HHB3x", 9, 1, 9) + struct.pack("<HH", 0, 0)  # if_tsresol = 10^-9
    idb_len = 20 + len(opts)
    idb = struct.pack("<IIHHI", 1, idb_len, linktype, 0, 65535) + opts + struct.pack("<I",
                                                                                    idb_len)
    parts = [shb, idb]
    for t, data in recs:
        pad = (-len(data)) % 4
        blen = 32 + len(data) + pad
        parts += (struct.pack("<IIIIIII", 6, blen, 0, t >> 32, t & 0xFFFFFFFF, len(data),
                              len(data)), data, bytes(pad), struct.pack("<I", blen))
    f.write(b"".join(parts))
