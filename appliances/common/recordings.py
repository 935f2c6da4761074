"""Event recordings in and out: AEDAT4 (through dv-processing), AEDAT 2.0 and 3.1 (aedat.py),
NumPy .npy/.npz and CSV.

Readers stream chunks of EVENT_DTYPE events so large files never sit in memory twice, and report
progress in their own units (bytes, events or µs of recording) for a progress bar. Conventions:

- t in µs, x/y in pixels, p > 0 is ON (+1), anything else OFF (−1): so 0/1 and −1/+1 polarity
  columns both read correctly.
- Sensor size comes from the file where it has it (AEDAT4 stream metadata; `width`/`height`
  arrays in an .npz); otherwise the caller decides (`Recording.width` is None).
- A malformed CSV row (wrong field count, not a number) or a non-finite value in a float array
  is counted in `dropped` and skipped; a file that cannot be read at all raises RecordingError.
- ``.aedat`` is AEDAT 2.0, 3.x or 4 by its first line; what an AEDAT 2.0 / 3.x reader skips
  (truncated records, invalid or out-of-order events, special and non-polarity records) is
  counted by reason in `skips` (the malformed ones in `dropped` too). Written, ``.aedat`` is
  AEDAT 2.0 (the DVS128 layout for a 128×128 sensor), which jAER and AedatTools read.
"""
from __future__ import annotations

import io
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from appliances.common.events import EVENT_DTYPE
from appliances.common.npzfile import save_npy, save_npz

FORMATS = {".aedat4": "aedat4", ".aedat": "aedat", ".npy": "npy", ".npz": "npz",
           ".csv": "csv", ".txt": "csv"}
#: AEDAT 2.0 / 3.x skips that are malformed input (the others are records of other kinds)
MALFORMED_SKIPS = ("truncated_bytes", "truncated_events", "invalid", "out_of_order")
CHUNK_EVENTS = 1 << 20
_ALIASES = {"t": ("t", "timestamp", "ts"), "x": ("x",), "y": ("y",), "p": ("p", "polarity", "pol")}


class RecordingError(Exception):
    """The file cannot be read or written as an event recording (message is user-facing)."""


def format_of(path: str | os.PathLike) -> str:
    ext = Path(path).suffix.lower()
    if ext not in FORMATS:
        raise RecordingError(f"{path}: unknown event file type {ext or '(none)'!r}; "
                             f"use one of {', '.join(sorted(FORMATS))}")
    return FORMATS[ext]


def _events(t, x, y, p) -> np.ndarray:
    out = np.empty(len(t), dtype=EVENT_DTYPE)
    out["t"] = t
    out["x"] = x
    out["y"] = y
    out["p"] = np.where(np.asarray(p) > 0, 1, -1)
    return out


@dataclass
class EventReader:
    """Chunks of one recording; `dropped` counts malformed records seen so far."""

    path: Path
    width: Optional[int] = None
    height: Optional[int] = None
    total: int = 0  # progress units for the whole file
    units: str = "events"
    dropped: int = 0
    skips: dict[str, int] = field(default_factory=dict)  # by reason (AEDAT 2.0 / 3.x)
    sensor: Optional[str] = None  # the sensor the file names, if it does
    _chunks: Iterator[tuple[np.ndarray, int]] = field(default_factory=lambda: iter(()),
                                                      repr=False)

    def chunks(self) -> Iterator[tuple[np.ndarray, int]]:
        """(events, progress units this chunk advanced) until the file ends."""
        return self._chunks


def open_events(path: str | os.PathLike, chunk: int = CHUNK_EVENTS) -> EventReader:
    """A reader for path, by extension; RecordingError if it is not a readable recording."""
    path = Path(path)
    kind = format_of(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    opener = {"aedat4": _open_aedat4, "aedat": _open_aedat, "npy": _open_npy, "npz": _open_npz,
              "csv": _open_csv}[kind]
    return opener(path, chunk)


def read_events(path: str | os.PathLike) -> tuple[np.ndarray, EventReader]:
    """The whole recording at once (tests, small files)."""
    reader = open_events(path)
    parts = [ev for ev, _ in reader.chunks()]
    return (np.concatenate(parts) if parts else np.empty(0, EVENT_DTYPE)), reader


# --- AEDAT4 ---------------------------------------------------------------------------------


def _dv_message(exc: Exception) -> str:
    """dv-processing errors carry a C++ stack trace; keep the line that says what went wrong."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    useful = [ln for ln in lines if not ln.startswith("/") and "Stacktrace" not in ln
              and not ln[:3].rstrip("#").isdigit()]
    return (useful[0] if useful else (lines[0] if lines else type(exc).__name__))[:300]


def _open_aedat4(path: Path, chunk: int) -> EventReader:
    import dv_processing as dv

    try:
        rec = dv.io.MonoCameraRecording(str(path))
    except RuntimeError as exc:
        raise RecordingError(f"{path}: not a readable AEDAT4 file ({_dv_message(exc)})") from None
    if not rec.isEventStreamAvailable():
        raise RecordingError(f"{path}: AEDAT4 file has no event stream")
    resolution = rec.getEventResolution()
    t0, t1 = rec.getTimeRange()
    from appliances.common.aedat import _sensor_from

    reader = EventReader(path, *(resolution or (None, None)), total=max(int(t1 - t0), 1),
                         units="us", sensor=_sensor_from(rec.getCameraName() or ""))

    def gen() -> Iterator[tuple[np.ndarray, int]]:
        last = t0
        while True:
            try:
                batch = rec.getNextEventBatch()
            except RuntimeError as exc:
                raise RecordingError(f"{path}: corrupt AEDAT4 data ({_dv_message(exc)})") from None
            if batch is None:
                return
            a = batch.numpy()
            if a.shape[0] == 0:
                continue
            ev = _events(a["timestamp"], a["x"], a["y"], a["polarity"])
            advance = int(ev["t"][-1]) - last
            last = int(ev["t"][-1])
            yield ev, max(advance, 0)

    reader._chunks = gen()
    return reader


def _open_aedat(path: Path, chunk: int) -> EventReader:
    """AEDAT 2.0 / 3.x (aedat.py), or AEDAT 4 under the .aedat name (dv-processing)."""
    from appliances.common import aedat

    version = aedat.sniff_version(path)
    if version is not None and version.startswith("4"):
        return _open_aedat4(path, chunk)
    fh = open(path, "rb")
    try:
        head = aedat.read_header(fh, path)
    except aedat.AedatError as exc:
        fh.close()
        raise RecordingError(str(exc)) from None
    size = path.stat().st_size
    reader = EventReader(path, head.width, head.height, total=max(size - head.data_offset, 1),
                         units="bytes", sensor=head.sensor)
    walk = aedat.iter_aedat2 if head.version.startswith("2") else aedat.iter_aedat3

    def gen() -> Iterator[tuple[np.ndarray, int]]:
        with fh:
            try:
                yield from walk(fh, head, path, chunk, reader.skips)
            except aedat.AedatError as exc:
                raise RecordingError(str(exc)) from None
            finally:
                reader.dropped += sum(reader.skips.get(k, 0) for k in MALFORMED_SKIPS)

    reader._chunks = gen()
    return reader


def to_dv_store(events: np.ndarray):
    """A dv.EventStore holding the events (dv-processing 2.0 has no bulk numpy constructor: this
    pushes tuples, ≈ 0.4 µs per event; callers keep it out of timed regions)."""
    import dv_processing as dv

    store = dv.EventStore()
    push = store.push_back
    for row in zip(events["t"].tolist(), events["x"].tolist(), events["y"].tolist(),
                   (events["p"] > 0).tolist()):
        push(row)
    return store


def from_dv_store(store) -> np.ndarray:
    a = store.numpy()
    if a.shape[0] == 0:
        return np.empty(0, EVENT_DTYPE)
    return _events(a["timestamp"], a["x"], a["y"], a["polarity"])


def _write_aedat4(path: Path, events: np.ndarray, width: int, height: int) -> None:
    import dv_processing as dv

    if events.shape[0] > 1 and np.any(np.diff(events["t"]) < 0):
        raise RecordingError(f"{path}: AEDAT4 needs events in time order; these are not")
    try:
        config = dv.io.MonoCameraWriter.EventOnlyConfig("eplcell-ldsi", (int(width), int(height)))
        writer = dv.io.MonoCameraWriter(str(path), config)
        for start in range(0, events.shape[0], CHUNK_EVENTS):
            writer.writeEvents(to_dv_store(events[start:start + CHUNK_EVENTS]))
        del writer  # closes the file
    except RuntimeError as exc:
        raise RecordingError(f"{path}: cannot write AEDAT4 ({_dv_message(exc)})") from None


# --- NumPy ----------------------------------------------------------------------------------


def _columns(arr: np.ndarray, where: str) -> tuple[np.ndarray, ...]:
    """t, x, y, p columns of a structured array (field aliases) or of an (N, 4) array."""
    if arr.dtype.names:
        cols = []
        for key, names in _ALIASES.items():
            hit = next((n for n in names if n in arr.dtype.names), None)
            if hit is None:
                raise RecordingError(f"{where}: no field {key!r} (fields: {arr.dtype.names})")
            cols.append(arr[hit])
        return tuple(cols)
    if arr.ndim == 2 and arr.shape[1] == 4 and arr.dtype.kind in "iuf":
        return tuple(arr[:, k] for k in range(4))
    raise RecordingError(f"{where}: expected a structured array with t, x, y, p or an (N, 4) "
                         f"array, got shape {arr.shape} dtype {arr.dtype}")


def _numeric_chunks(cols: tuple[np.ndarray, ...], reader: EventReader,
                    chunk: int) -> Iterator[tuple[np.ndarray, int]]:
    n = len(cols[0])
    for start in range(0, n, chunk):
        part = [np.asarray(c[start:start + chunk]) for c in cols]
        if any(c.dtype.kind == "f" for c in part):
            ok = np.logical_and.reduce([np.isfinite(c) for c in part if c.dtype.kind == "f"])
            reader.dropped += int((~ok).sum())
            part = [c[ok] for c in part]
        yield _events(*part), min(chunk, n - start)


def _open_npy(path: Path, chunk: int) -> EventReader:
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise RecordingError(f"{path}: not a readable .npy file ({exc})") from None
    cols = _columns(arr, str(path))
    reader = EventReader(path, total=len(cols[0]))
    reader._chunks = _numeric_chunks(cols, reader, chunk)
    return reader


def _open_npz(path: Path, chunk: int) -> EventReader:
    try:
        z = np.load(path, allow_pickle=False)
        keys = set(z.files)
        if "events" in keys:
            cols = _columns(z["events"], f"{path}[events]")
        elif {"t", "x", "y", "p"} <= keys:
            cols = tuple(z[k] for k in "txyp")
        else:
            raise RecordingError(f"{path}: needs an 'events' array or t, x, y, p arrays "
                                 f"(has {', '.join(sorted(keys)) or 'nothing'})")
        width = int(z["width"]) if "width" in keys else None
        height = int(z["height"]) if "height" in keys else None
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise RecordingError(f"{path}: not a readable .npz file ({exc})") from None
    if len({len(c) for c in cols}) != 1:
        raise RecordingError(f"{path}: t, x, y, p have different lengths")
    reader = EventReader(path, width, height, total=len(cols[0]))
    reader._chunks = _numeric_chunks(cols, reader, chunk)
    return reader


# --- CSV ------------------------------------------------------------------------------------


def _parse_rows_slowly(lines: list[str], order: list[int], reader: EventReader) -> np.ndarray:
    """Row by row, for a chunk the fast parser refused: keep good rows, count bad ones."""
    good = []
    for line in lines:
        fields = line.split(",")
        if len(fields) != 4:
            reader.dropped += 1
            continue
        try:
            values = [float(f) for f in fields]
        except ValueError:
            reader.dropped += 1
            continue
        if not all(np.isfinite(values)):
            reader.dropped += 1
            continue
        good.append(values)
    return np.array(good, dtype=np.float64).reshape(-1, 4)[:, order]


def _open_csv(path: Path, chunk: int) -> EventReader:
    size = path.stat().st_size
    try:
        fh = open(path, "r", encoding="ascii", errors="replace", newline="")
        first = fh.readline()
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read ({exc})") from None
    order = [0, 1, 2, 3]
    head = [f.strip().lower() for f in first.split(",")]
    pending: list[str] = []
    try:
        [float(f) for f in head]
        pending.append(first)  # no header: t,x,y,p
    except ValueError:
        names = {alias: key for key, aliases in _ALIASES.items() for alias in aliases}
        keys = [names.get(h) for h in head]
        if sorted(k for k in keys if k) != ["p", "t", "x", "y"] or len(keys) != 4:
            fh.close()
            raise RecordingError(f"{path}: CSV header {first.strip()!r} is not t,x,y,p "
                                 "(in any order)")
        order = [keys.index(k) for k in "txyp"]
    reader = EventReader(path, total=max(size, 1), units="bytes")

    def gen() -> Iterator[tuple[np.ndarray, int]]:
        with fh:
            lines = pending
            while True:
                batch = lines + fh.readlines(chunk * 24)
                lines = []
                if not batch:
                    return
                batch = [ln for ln in batch if ln.strip() and not ln.lstrip().startswith("#")]
                step = sum(len(ln) for ln in batch)
                try:
                    table = np.loadtxt(io.StringIO("".join(batch)), delimiter=",",
                                       dtype=np.float64, ndmin=2)
                    if table.shape[1] != 4 or not np.isfinite(table).all():
                        raise ValueError("shape")
                    table = table[:, order]
                except ValueError:
                    table = _parse_rows_slowly(batch, order, reader)
                yield _events(*(table[:, k].astype(np.int64) for k in range(4))), step

    reader._chunks = gen()
    return reader


# --- writing --------------------------------------------------------------------------------


def write_events(path: str | os.PathLike, events: np.ndarray, width: int, height: int) -> None:
    """Write events in the format given by path's extension."""
    path = Path(path)
    kind = format_of(path)
    try:
        if kind == "aedat4":
            _write_aedat4(path, events, width, height)
        elif kind == "aedat":
            from appliances.common.aedat import AedatError, write_aedat2

            try:
                write_aedat2(path, events, width, height)
            except AedatError as exc:
                raise RecordingError(f"{path}: {exc}") from None
        elif kind == "npy":
            save_npy(path, events)
        elif kind == "npz":
            save_npz(path, events=events, width=np.int64(width), height=np.int64(height))
        else:
            with open(path, "w", encoding="ascii") as fh:
                fh.write("t,x,y,p\n")
                np.savetxt(fh, np.column_stack([events[k].astype(np.int64) for k in "txyp"]),
                           fmt="%d", delimiter=",")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot write ({exc})") from None
