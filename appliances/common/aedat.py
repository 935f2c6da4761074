"""AEDAT 2.0 (jAER) and AEDAT 3.1 (cAER / DV) event files: reader and writer.

Neither format has a well-kept Python reader that streams, checks and reports (docs/
bench_ldsi.md, "Real sensor files", says what tonic, dv-processing and aedat read), so this module
reads them itself; AEDAT 4 stays with dv-processing (recordings.py). Facts used, from iniVation's
format documentation and its AedatTools importers:

AEDAT 2.0: ASCII header lines starting with ``#`` (the first ``#!AER-DAT2.0``; ``# AEChip:``
names the sensor), then big-endian records of ``int32 address, int32 timestamp`` (µs). Address
layouts:

- DVS128 (``Tmpdiff128``/``DVS128`` chips): bit 15 an external (special) event; y = bits 8–14,
  x = bits 1–7, bit 0 the polarity, **0 = ON**;
- DAVIS (every ``DAVIS…`` chip): bit 31 set = an APS/IMU sample, bit 10 set = a special event;
  a DVS event has both clear: y = bits 22–30, x = bits 12–21, bit 11 the polarity, 1 = ON.

Addresses are taken as stored (AedatTools' convention; jAER draws y upwards, so a picture of
them may be upside down: filtering and tracking do not care). The 32-bit timestamp wraps after
2^32 µs (71 min): a drop of more than half that is a wrap and is unwrapped.

AEDAT 3.1: header lines up to ``#!END-HEADER\\r\\n`` (``#!AER-DAT3.1``, ``#Source 1: DVS128``
…), then packets, each a 28-byte little-endian header ``int16 eventType, int16 eventSource,
int32 eventSize, int32 eventTSOffset, int32 eventTSOverflow, int32 eventCapacity, int32
eventNumber, int32 eventValid`` and eventCapacity × eventSize bytes. Polarity packets (type 1,
8-byte events): ``uint32 data`` (bit 0 valid, bit 1 polarity 1 = ON, y = bits 2–16, x = bits
17–31, origin top left) and ``int32 timestamp``; the full time is eventTSOverflow << 31 |
timestamp. Other packet types are skipped by their size; invalid events (valid bit 0) are
counted and skipped. AEDAT 3.0 files are read the same way.

Bad input never raises past RecordingError (one line): a file that is no AEDAT, a corrupt packet
header or a sensor size that does not hold its events; what can be skipped is skipped and
counted in the reader's ``skips`` (truncated records at the end, invalid events, events out of
time order, special and non-polarity records).
"""
from __future__ import annotations

import os
import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Iterator, Optional

import numpy as np

from appliances.common.events import EVENT_DTYPE
from appliances.common.npzfile import PacedFile

MAGIC_PREFIX = b"#!AER-DAT"
#: header lines read at most (a header is a few dozen lines; more means this is no AEDAT file)
MAX_HEADER_BYTES = 1 << 20
_REC2 = np.dtype([("addr", ">u4"), ("ts", ">u4")])
_POL3 = np.dtype([("data", "<u4"), ("ts", "<i4")])
_PKT3 = struct.Struct("<hhiiiiii")
POLARITY_EVENT = 1
#: a packet header beyond these is corrupt (cAER writes packets of a few thousand events)
_MAX_EVENT_SIZE = 1 << 16
_MAX_PACKET_BYTES = 1 << 30

#: sensor name (lower case, as in headers) -> (width, height, address layout of AEDAT 2.0)
SENSORS: dict[str, tuple[int, int, str]] = {
    "dvs128": (128, 128, "dvs128"), "tmpdiff128": (128, 128, "dvs128"),
    "davis128": (128, 128, "davis"), "davis208": (208, 192, "davis"),
    "davis240": (240, 180, "davis"), "davis346": (346, 260, "davis"),
    "davis640": (640, 480, "davis"), "dvxplorer": (640, 480, "davis"),
    "dvxplorerlite": (320, 240, "davis"), "dvxplorer_lite": (320, 240, "davis"),
}


class AedatError(Exception):
    """The file is not a readable AEDAT 2.0 / 3.x file (message is user-facing, one line)."""


@dataclass(frozen=True)
class AedatHeader:
    version: str  # "2.0", "3.1" ...
    data_offset: int  # first byte after the header
    sensor: Optional[str]  # the sensor name the header gives, lower case, if any
    width: Optional[int]
    height: Optional[int]
    layout: str  # AEDAT 2.0 address layout: "dvs128" or "davis" ("davis" for 3.x: unused)
    time_offset_us: int = 0  # "# Time-Offset-us:" (our AEDAT 2.0 writer's), added back


def sniff_version(path: str | Path) -> Optional[str]:
    """"2.0", "3.1", "4.0" … from the first line, or None if it is no AEDAT magic."""
    try:
        with open(path, "rb") as fh:
            first = fh.readline(64)
    except OSError:
        return None
    m = re.match(rb"#!AER-DAT(\d+\.\d+)", first)
    return m.group(1).decode() if m else None


def _sensor_from(text: str) -> Optional[str]:
    """The sensor a header line names, matched against SENSORS (longest name first)."""
    t = text.lower().replace(" ", "")
    for name in sorted(SENSORS, key=len, reverse=True):
        if name in t:
            return name
    return None


def read_header(fh: BinaryIO, path: Path) -> AedatHeader:
    first = fh.readline(64)
    m = re.match(rb"#!AER-DAT(\d+)\.(\d+)", first)
    if not m:
        raise AedatError(f"{path}: not an AEDAT file (no #!AER-DAT magic)")
    major = int(m.group(1))
    version = f"{m.group(1).decode()}.{m.group(2).decode()}"
    if major not in (2, 3):
        raise AedatError(f"{path}: AEDAT {version} is not read here (2.0 and 3.x are; AEDAT 4 "
                         "by its .aedat4 extension)")
    sensor = None
    size = None
    offset = 0
    while True:
        pos = fh.tell()
        if pos > MAX_HEADER_BYTES:
            raise AedatError(f"{path}: AEDAT header longer than {MAX_HEADER_BYTES} bytes")
        line = fh.readline(4096)
        if not line:
            if major == 3:
                raise AedatError(f"{path}: AEDAT {version} header has no #!END-HEADER")
            break
        if major == 2 and not line.startswith(b"#"):
            fh.seek(pos)
            break
        text = line.decode("ascii", "replace")
        if major == 3 and text.startswith("#!END-HEADER"):
            break
        low = text.lower()
        if low.startswith("# time-offset-us:"):
            try:
                offset = int(text.split(":", 1)[1])
            except ValueError:
                raise AedatError(f"{path}: bad header line {text.strip()!r}") from None
        if sensor is None and ("aechip" in low or low.startswith("#source")
                               or low.startswith("#-source")):
            sensor = _sensor_from(text)
            wh = re.search(r"(\d{2,5})\s*x\s*(\d{2,5})", text)
            if wh:
                size = (int(wh.group(1)), int(wh.group(2)))
    w, h, layout = SENSORS.get(sensor, (None, None, "dvs128" if major == 2 else "davis"))
    if sensor is None and size is not None:  # e.g. "# AEChip: DAVIS 320x240" (our writer)
        w, h = size
        layout = "dvs128" if (w, h) == (128, 128) else "davis"
    return AedatHeader(version, fh.tell(), sensor, w, h, layout, offset)


# --- decoding (pure functions over numpy arrays) ---------------------------------------------


def decode_aedat2(addr: np.ndarray, layout: str) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                          np.ndarray]:
    """(keep mask, x, y, p) of AEDAT 2.0 addresses; keep is False for non-DVS records."""
    addr = addr.astype(np.uint32)
    if layout == "dvs128":
        keep = (addr & 0x8000) == 0
        x = (addr >> 1) & 0x7F
        y = (addr >> 8) & 0x7F
        p = np.where(addr & 1, -1, 1)  # bit 0 clear = ON
    else:
        keep = (addr & 0x8000_0400) == 0
        x = (addr >> 12) & 0x3FF
        y = (addr >> 22) & 0x1FF
        p = np.where(addr & 0x800, 1, -1)
    return keep, x, y, p


def encode_aedat2(x: np.ndarray, y: np.ndarray, p: np.ndarray, layout: str) -> np.ndarray:
    x = np.asarray(x).astype(np.uint32)
    y = np.asarray(y).astype(np.uint32)
    on = np.asarray(p) > 0
    if layout == "dvs128":
        if (x > 0x7F).any() or (y > 0x7F).any():
            raise AedatError("DVS128 addresses hold x, y < 128")
        return (y << 8) | (x << 1) | np.where(on, 0, 1).astype(np.uint32)
    if (x > 0x3FF).any() or (y > 0x1FF).any():
        raise AedatError("DAVIS AEDAT 2.0 addresses hold x < 1024, y < 512")
    return (y << 22) | (x << 12) | (on.astype(np.uint32) << 11)


class _Order:
    """Drops events older than the latest seen (counted): the filter and tracker need order.
    AEDAT 2.0's 32-bit time is unwrapped first."""

    def __init__(self, wrap_bits: int = 0) -> None:
        self.last = None
        self.offset = 0
        self.prev_raw = None
        self.wrap = 1 << wrap_bits if wrap_bits else 0
        self.dropped = 0

    def unwrap(self, raw: np.ndarray) -> np.ndarray:
        """µs with the wraps of a counter of `wrap` ticks added back (drops > half of it)."""
        t = raw.astype(np.int64)
        if not self.wrap or not len(t):
            return t
        prev = t[0] if self.prev_raw is None else self.prev_raw
        d = np.diff(np.concatenate([[prev], t]))
        wraps = np.cumsum(d < -(self.wrap // 2))
        self.prev_raw = int(t[-1])
        out = t + self.offset + wraps * self.wrap
        self.offset += int(wraps[-1]) * self.wrap
        return out

    def keep(self, t: np.ndarray) -> np.ndarray:
        """Mask of the events not older than every earlier one."""
        if not len(t):
            return np.ones(0, bool)
        start = t[0] if self.last is None else max(self.last, t[0])
        running = np.maximum.accumulate(np.concatenate([[start], t]))[1:]
        ok = t >= running
        self.last = int(running[-1])
        self.dropped += int((~ok).sum())
        return ok


def _events(t, x, y, p) -> np.ndarray:
    out = np.empty(len(t), dtype=EVENT_DTYPE)
    out["t"], out["x"], out["y"], out["p"] = t, x, y, p
    return out


def iter_aedat2(fh: BinaryIO, head: AedatHeader, path: Path, chunk: int,
                skips: dict[str, int]) -> Iterator[tuple[np.ndarray, int]]:
    """(events, bytes advanced) per chunk of records."""
    order = _Order(wrap_bits=32)
    while True:
        raw = fh.read(chunk * 8)
        if not raw:
            break
        whole = len(raw) // 8 * 8
        if whole < len(raw):
            skips["truncated_bytes"] = skips.get("truncated_bytes", 0) + len(raw) - whole
        rec = np.frombuffer(raw[:whole], dtype=_REC2)
        keep, x, y, p = decode_aedat2(rec["addr"], head.layout)
        skips["special"] = skips.get("special", 0) + int((~keep).sum())
        t = order.unwrap(rec["ts"]) + head.time_offset_us
        ok = order.keep(t[keep])
        ev = _events(t[keep][ok], x[keep][ok], y[keep][ok], p[keep][ok])
        yield ev, len(raw)
        if whole < len(raw):
            break
    skips["out_of_order"] = skips.get("out_of_order", 0) + order.dropped


def iter_aedat3(fh: BinaryIO, head: AedatHeader, path: Path, chunk: int,
                skips: dict[str, int]) -> Iterator[tuple[np.ndarray, int]]:
    """(events, bytes advanced) per packet group of about `chunk` events."""
    order = _Order()
    total = os.fstat(fh.fileno()).st_size
    parts: list[np.ndarray] = []
    n_parts = 0
    advanced = 0
    while True:
        offset = fh.tell()
        hdr = fh.read(_PKT3.size)
        if not hdr:
            break
        if len(hdr) < _PKT3.size:
            skips["truncated_bytes"] = skips.get("truncated_bytes", 0) + len(hdr)
            break
        etype, _source, esize, _tsoff, overflow, capacity, number, _valid = _PKT3.unpack(hdr)
        if (etype < 0 or not 0 < esize <= _MAX_EVENT_SIZE or capacity < 0 or number < 0
                or number > capacity or capacity * esize > _MAX_PACKET_BYTES or overflow < 0):
            raise AedatError(f"{path}: corrupt AEDAT {head.version} packet header at byte "
                             f"{offset} (type {etype}, size {esize}, capacity {capacity}, "
                             f"number {number})")
        size = capacity * esize
        advanced += _PKT3.size + size
        if etype != POLARITY_EVENT:
            skips["other_packets"] = skips.get("other_packets", 0) + 1
            if fh.seek(size, 1) > total:
                skips["truncated_bytes"] = skips.get("truncated_bytes", 0) + total - offset
                break
            continue
        if esize != _POL3.itemsize:
            raise AedatError(f"{path}: polarity packet at byte {offset} has {esize}-byte "
                             "events (8 expected)")
        body = fh.read(size)
        have = min(len(body) // esize, number)
        if len(body) < size:
            skips["truncated_events"] = skips.get("truncated_events", 0) + (number - have)
        ev = np.frombuffer(body[:have * esize], dtype=_POL3)
        d = ev["data"]
        valid = (d & 1) == 1
        skips["invalid"] = skips.get("invalid", 0) + int((~valid).sum())
        d = d[valid]
        t = (np.int64(overflow) << 31) | ev["ts"][valid].astype(np.int64)
        ok = order.keep(t)
        parts.append(_events(t[ok], (d >> 17)[ok] & 0x7FFF, (d >> 2)[ok] & 0x7FFF,
                             np.where(d[ok] & 2, 1, -1)))
        n_parts += int(ok.sum())
        if len(body) < size:
            break
        if n_parts >= chunk:
            yield np.concatenate(parts), advanced
            parts, n_parts, advanced = [], 0, 0
    if parts or advanced:
        yield (np.concatenate(parts) if parts else np.empty(0, EVENT_DTYPE)), advanced
    skips["out_of_order"] = skips.get("out_of_order", 0) + order.dropped


# --- writing ----------------------------------------------------------------------------------


def write_aedat2(path: str | Path, events: np.ndarray, width: int, height: int) -> None:
    """AEDAT 2.0: the DVS128 layout for a 128×128 sensor, the DAVIS layout otherwise. Times
    that do not fit its 32-bit µs (e.g. µs since the epoch) start from 0 at the first event
    (as iniVation's aedat4to2 does); the header line "# Time-Offset-us:" says by how much
    and read_header adds it back."""
    layout = "dvs128" if (width, height) == (128, 128) else "davis"
    known = {(240, 180): "DAVIS240C", (346, 260): "DAVIS346B", (640, 480): "DAVIS640"}
    chip = "DVS128" if layout == "dvs128" else known.get((width, height),
                                                         f"DAVIS {width}x{height}")
    addr = encode_aedat2(events["x"], events["y"], events["p"], layout)
    rec = np.empty(len(events), dtype=_REC2)
    rec["addr"] = addr
    t = events["t"].astype(np.int64)
    offset = 0
    if len(t) and (t.min() < 0 or t.max() > 0xFFFF_FFFF):
        offset = int(t[0])
    rec["ts"] = ((t - offset) & 0xFFFF_FFFF).astype(np.uint32)
    with PacedFile(path) as fh:  # the events in 64 KiB writes, beside a running cell too
        fh.write(b"#!AER-DAT2.0\r\n")
        fh.write(b"# This is a raw AE data file written by eplcell\r\n")
        fh.write(b"# Data format is int32 address, int32 timestamp (8 bytes total), repeated "
                 b"for each event\r\n")
        fh.write(b"# Timestamps tick is 1 us\r\n")
        fh.write(f"# AEChip: {chip}\r\n".encode())
        if offset:
            fh.write(f"# Time-Offset-us: {offset}\r\n".encode())
        fh.write(b"# End of ASCII Header\r\n")
        fh.write(rec.tobytes())


def write_aedat31(path: str | Path, events: np.ndarray, width: int, height: int,
                  packet: int = 4096, sensor: str | None = None) -> None:
    """AEDAT 3.1 with one polarity packet per `packet` events (each packet's eventTSOverflow
    from its first event; an event whose time needs another overflow starts a new packet)."""
    name = sensor or ("DVS128" if (width, height) == (128, 128) else f"DAVIS {width}x{height}")
    t = events["t"].astype(np.int64)
    if len(t) and (t < 0).any():
        raise AedatError("AEDAT 3.1 holds times >= 0 µs")
    data = ((events["x"].astype(np.uint32) << 17) | (events["y"].astype(np.uint32) << 2)
            | ((events["p"] > 0).astype(np.uint32) << 1) | np.uint32(1))
    with open(path, "wb") as fh:
        fh.write(b"#!AER-DAT3.1\r\n#Format: RAW\r\n")
        fh.write(f"#Source 1: {name}\r\n".encode())
        fh.write(b"#Start-Time: 1970-01-01 00:00:00 (TZ+0000)\r\n#!END-HEADER\r\n")
        i, n = 0, len(t)
        while i < n:
            over = int(t[i] >> 31)
            j = min(i + packet, n)
            same = np.flatnonzero((t[i:j] >> 31) != over)
            if len(same):
                j = i + int(same[0])
            rec = np.empty(j - i, dtype=_POL3)
            rec["data"] = data[i:j]
            rec["ts"] = (t[i:j] & 0x7FFF_FFFF).astype(np.int32)
            fh.write(_PKT3.pack(POLARITY_EVENT, 1, 8, 4, over, j - i, j - i, j - i))
            fh.write(rec.tobytes())
            i = j
