"""Capture files (classic pcap and pcapng) read whole into one buffer plus per-record arrays.

The analysis is vectorised, so instead of yielding records one by one (as `epltools.pcap.read_pcap`
does for replay) this reader walks the record headers once in a tight loop that only follows
the length fields, then gathers timestamps, lengths and link types with numpy. The packet bytes
stay where they are in the file buffer; later passes index into it.

Supported: pcap (µs and ns magic, either byte order, FCS-length bits of the link type) and
pcapng (SHB, IDB with if_tsresol / if_tsoffset, EPB; several interfaces with their own link
types; one byte order per file). tshark writes pcapng by default, so no `-F pcap` is needed.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PCAP_MAGIC_US = 0xA1B2C3D4
PCAP_MAGIC_NS = 0xA1B23C4D
PCAPNG_SHB = 0x0A0D0D0A
PCAPNG_IDB = 0x00000001
PCAPNG_EPB = 0x00000006
PCAPNG_BOM = 0x1A2B3C4D
_OPT_IF_TSRESOL = 9
_OPT_IF_TSOFFSET = 14


class CaptureError(ValueError):
    """A file that cannot be read as a capture at all (one line, for the CLI)."""


@dataclass(frozen=True, slots=True)
class Capture:
    """Every whole record of a capture file, as arrays over the file's bytes."""

    raw: bytes  # the whole file
    buf: np.ndarray  # uint8 view of `raw`
    data_off: np.ndarray  # int64: offset of each record's packet bytes in `raw`
    caplen: np.ndarray  # int64: captured octets of each record (FCS removed)
    t_ns: np.ndarray  # int64: timestamp, ns since the epoch
    linktype: np.ndarray  # int32: link type of each record
    format: str  # "pcap" or "pcapng"
    truncated: int  # records dropped because the file ends or a block is malformed

    def __len__(self) -> int:
        return len(self.data_off)


def read_capture(path: str | Path) -> Capture:
    """Read a pcap or pcapng file; raises CaptureError (or OSError) with a one-line reason."""
    raw = Path(path).read_bytes()
    if len(raw) < 4:
        raise CaptureError("not a capture file: fewer than 4 octets")
    if struct.unpack_from("<I", raw)[0] == PCAPNG_SHB:
        return _read_pcapng(raw)
    return _read_pcap(raw)


def gather_u32(buf: np.ndarray, pos: np.ndarray, big: bool) -> np.ndarray:
    """The 32-bit unsigned integers at byte offsets `pos` (int64 array)."""
    b = buf[pos[:, None] + np.arange(4)]
    return np.ascontiguousarray(b).view(">u4" if big else "<u4").ravel().astype(np.int64)


def _read_pcap(raw: bytes) -> Capture:
    if len(raw) < 24:
        raise CaptureError("not a pcap file: shorter than its 24-octet global header")
    for endian in "<>":
        magic = struct.unpack_from(endian + "I", raw)[0]
        if magic in (PCAP_MAGIC_US, PCAP_MAGIC_NS):
            break
    else:
        raise CaptureError(f"not a pcap or pcapng file (magic 0x{raw[:4].hex()})")
    scale = 1 if magic == PCAP_MAGIC_NS else 1000
    big = endian == ">"
    network = struct.unpack_from(endian + "I", raw, 20)[0]
    linktype = network & 0xFFFF
    fcs = 2 * ((network >> 28) & 0xF) if network & 0x04000000 else 0

    # The one sequential step: follow incl_len from record to record.
    positions: list[int] = []
    append = positions.append
    incl_at = struct.Struct(endian + "I").unpack_from
    pos, end = 24, len(raw)
    while pos + 16 <= end:
        nxt = pos + 16 + incl_at(raw, pos + 8)[0]
        if nxt > end:
            break
        append(pos)
        pos = nxt
    truncated = int(pos != end)

    buf = np.frombuffer(raw, dtype=np.uint8)
    p = np.asarray(positions, dtype=np.int64)
    sec, frac, incl = (gather_u32(buf, p + k, big) for k in (0, 4, 8))
    caplen = np.maximum(incl - fcs, 0)
    return Capture(raw, buf, p + 16, caplen, sec * 1_000_000_000 + frac * scale,
                   np.full(len(p), linktype, dtype=np.int32), "pcap", truncated)


@dataclass(slots=True)
class _Interface:
    linktype: int
    mult: int = 1000  # ns per tick is mult / div (default resolution 1 µs)
    div: int = 1
    offset_s: int = 0


def _idb(raw: bytes, pos: int, blen: int, e: str) -> _Interface:
    linktype = struct.unpack_from(e + "H", raw, pos + 8)[0]
    iface = _Interface(linktype)
    o, end = pos + 16, pos + blen - 4
    while o + 4 <= end:
        code, n = struct.unpack_from(e + "HH", raw, o)
        if code == 0:
            break
        v = o + 4
        if code == _OPT_IF_TSRESOL and n >= 1:
            r = raw[v]
            if r & 0x80:  # a power of two: 2^-k s per tick
                iface.mult, iface.div = 1_000_000_000, 1 << (r & 0x7F)
            else:  # a power of ten: 10^-k s per tick
                k = r
                iface.mult, iface.div = (10 ** (9 - k), 1) if k <= 9 else (1, 10 ** (k - 9))
        elif code == _OPT_IF_TSOFFSET and n >= 8:
            iface.offset_s = struct.unpack_from(e + "q", raw, v)[0]
        o = v + ((n + 3) & ~3)
    return iface


def _read_pcapng(raw: bytes) -> Capture:
    end = len(raw)
    interfaces: list[_Interface] = []
    sections: list[tuple[int, int]] = []  # (position of SHB, index of its first interface)
    epbs: list[int] = []
    append = epbs.append
    e = ""
    two = None
    pos, truncated = 0, 0
    while pos + 12 <= end:
        if raw[pos:pos + 4] == b"\n\r\r\n":  # SHB: its byte order magic decides the endianness
            bom = raw[pos + 8:pos + 12]
            se = "<" if bom == b"\x4d\x3c\x2b\x1a" else ">" if bom == b"\x1a\x2b\x3c\x4d" else ""
            if not se:
                raise CaptureError("pcapng section header with a bad byte-order magic")
            if e and se != e:
                raise CaptureError("pcapng sections of mixed byte order are not supported")
            e = se
            two = struct.Struct(e + "II").unpack_from
            sections.append((pos, len(interfaces)))
        if two is None:
            raise CaptureError("pcapng file does not start with a section header block")
        btype, blen = two(raw, pos)
        if blen < 12 or blen & 3 or pos + blen > end:
            truncated = 1
            break
        if btype == PCAPNG_EPB:
            append(pos)
        elif btype == PCAPNG_IDB:
            interfaces.append(_idb(raw, pos, blen, e))
        pos += blen
    if pos < end and not truncated:
        truncated = 1

    buf = np.frombuffer(raw, dtype=np.uint8)
    p = np.asarray(epbs, dtype=np.int64)
    big = e == ">"
    local_if, hi, lo, incl = (gather_u32(buf, p + k, big) for k in (8, 12, 16, 20))
    starts = np.asarray([s for s, _ in sections], dtype=np.int64)
    bases = np.asarray([b for _, b in sections], dtype=np.int64)
    sec = np.searchsorted(starts, p, side="right") - 1
    gid = bases[sec] + local_if
    ok = (gid < len(interfaces)) & (incl <= gather_blen(buf, p, big) - 32)
    truncated += int(np.count_nonzero(~ok))
    p, gid, hi, lo, incl = p[ok], gid[ok], hi[ok], lo[ok], incl[ok]

    ticks = (hi << 32) | lo
    t_ns = np.zeros(len(p), dtype=np.int64)
    linktype = np.zeros(len(p), dtype=np.int32)
    for i, iface in enumerate(interfaces):
        m = gid == i
        if not m.any():
            continue
        tk = ticks[m]
        if iface.div == 1:
            t = tk * iface.mult
        elif iface.mult == 1:
            t = tk // iface.div
        else:  # 2^-k resolution: split so that the product stays inside int64
            t = (tk // iface.div) * iface.mult + ((tk % iface.div) * iface.mult) // iface.div
        t_ns[m] = t + iface.offset_s * 1_000_000_000
        linktype[m] = iface.linktype
    return Capture(raw, buf, p + 28, incl, t_ns, linktype, "pcapng", truncated)


def gather_blen(buf: np.ndarray, p: np.ndarray, big: bool) -> np.ndarray:
    return gather_u32(buf, p + 4, big)
