"""pcap files with nanosecond timestamps (the format Wireshark and tshark read natively).

Captures keep the kernel's receive timestamp of every frame, so the latency analysis works on
the same times the nodes saw. Link type 1 (Ethernet) for raw captures, 101 (raw IPv4) is not
used: UDP captures are written as Ethernet+IPv4+UDP so one reader serves both.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import BinaryIO, Iterator

PCAP_MAGIC_NS = 0xA1B23C4D
PCAP_MAGIC_US = 0xA1B2C3D4
LINKTYPE_ETHERNET = 1
_GLOBAL = struct.Struct("<IHHiIII")
_RECORD = struct.Struct("<IIII")


class PcapWriter:
    """Append Ethernet frames with ns timestamps to a pcap file."""

    def __init__(self, f: BinaryIO, snaplen: int = 65535) -> None:
        self._f = f
        f.write(_GLOBAL.pack(PCAP_MAGIC_NS, 2, 4, 0, 0, snaplen, LINKTYPE_ETHERNET))
        self.count = 0

    def write(self, t_ns: int, frame: bytes | memoryview) -> None:
        s, ns = divmod(t_ns, 1_000_000_000)
        n = len(frame)
        self._f.write(_RECORD.pack(s, ns, n, n))
        self._f.write(frame)
        self.count += 1

    def flush(self) -> None:
        self._f.flush()


@dataclass(frozen=True, slots=True)
class PcapRecord:
    t_ns: int
    data: bytes


def read_pcap(f: BinaryIO) -> Iterator[PcapRecord]:
    """Yield the records of a little- or big-endian, µs or ns pcap file."""
    head = f.read(_GLOBAL.size)
    if len(head) < _GLOBAL.size:
        raise ValueError("not a pcap file: shorter than its global header")
    magic_le = struct.unpack("<I", head[:4])[0]
    magic_be = struct.unpack(">I", head[:4])[0]
    if magic_le in (PCAP_MAGIC_NS, PCAP_MAGIC_US):
        endian, magic = "<", magic_le
    elif magic_be in (PCAP_MAGIC_NS, PCAP_MAGIC_US):
        endian, magic = ">", magic_be
    else:
        raise ValueError(f"not a pcap file (magic 0x{magic_le:08X}); pcapng is not supported")
    scale = 1 if magic == PCAP_MAGIC_NS else 1000
    linktype = struct.unpack(endian + "I", head[20:24])[0]
    if linktype != LINKTYPE_ETHERNET:
        raise ValueError(f"pcap link type {linktype} is not Ethernet (1)")
    rec = struct.Struct(endian + "IIII")
    while True:
        h = f.read(rec.size)
        if len(h) < rec.size:
            return
        s, frac, incl, _orig = rec.unpack(h)
        data = f.read(incl)
        if len(data) < incl:
            return  # a capture cut short: keep what is whole
        yield PcapRecord(s * 1_000_000_000 + frac * scale, data)
