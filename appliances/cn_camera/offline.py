"""Filter a recorded event file with LDSI and measure the data reduction (docs/DESIGN.md, "Tools").

Streams the input chunk by chunk through one Ldsi object (state carries across chunks, exactly
as in the CN), collects the Player events, and writes them in the output's format. The user-facing
command is `eplcell ldsi` (eplcell/commands/ldsi.py); this module has no click in it.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from appliances.cn_camera.ldsi import Ldsi, LdsiParams, warm_up
from appliances.common.events import EVENT_DTYPE
from appliances.common.recordings import RecordingError, format_of, open_events, write_events

DEFAULT_SENSOR = (128, 128)  # the paper's SCD camera, when the file does not say


class OutsideSensorError(RecordingError):
    """Events with addresses beyond the sensor: wrong --width/--height or a corrupt file."""


@dataclass(frozen=True)
class OfflineReport:
    input: str
    output: str
    width: int
    height: int
    sensor_from: str  # "file", "options" or "default"
    params: dict
    events_in: int
    events_out: int
    dropped: int  # malformed records skipped while reading
    skips: dict  # AEDAT 2.0 / 3.x: what the reader skipped, by reason
    border: int  # inputs on the sensor's outer ring (no Dlayer unit)
    filter_s: float  # time inside Ldsi.process
    total_s: float  # wall time, reading and writing included

    @property
    def reduction(self) -> float:
        return 1.0 - self.events_out / self.events_in if self.events_in else 0.0

    @property
    def events_per_s(self) -> float:
        return self.events_in / self.filter_s if self.filter_s > 0 else 0.0

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["reduction"] = self.reduction
        d["events_per_s"] = self.events_per_s
        d["overall_events_per_s"] = self.events_in / self.total_s if self.total_s > 0 else 0.0
        return d


def _sensor(reader, width: Optional[int], height: Optional[int]) -> tuple[int, int, str]:
    if reader.width is not None and reader.height is not None:
        if (width is not None and width != reader.width) or (
                height is not None and height != reader.height):
            raise RecordingError(f"{reader.path}: the file says {reader.width}×{reader.height}, "
                                 f"the options say {width}×{height}")
        return reader.width, reader.height, "file"
    if width is not None or height is not None:
        return (width or DEFAULT_SENSOR[0]), (height or DEFAULT_SENSOR[1]), "options"
    return DEFAULT_SENSOR[0], DEFAULT_SENSOR[1], "default"


def _check_inside(ev: np.ndarray, offset: int, width: int, height: int, path: Path) -> None:
    bad = (ev["x"] < 0) | (ev["x"] >= width) | (ev["y"] < 0) | (ev["y"] >= height)
    if bad.any():
        k = int(np.argmax(bad))
        raise OutsideSensorError(
            f"{path}: {int(bad.sum())} event(s) outside the {width}×{height} sensor, the first "
            f"is event #{offset + k} at x={int(ev['x'][k])}, y={int(ev['y'][k])}; "
            "give the sensor size with --width/--height")


def filter_recording(src: str | Path, dst: str | Path, params: LdsiParams,
                     width: Optional[int] = None, height: Optional[int] = None,
                     split_polarity: bool = False,
                     progress: Optional[Callable[[int, int], None]] = None) -> OfflineReport:
    """Filter src into dst; progress(advance, total) is called after every chunk."""
    started = time.perf_counter()
    format_of(dst)  # refuse an unknown output type before doing any work
    reader = open_events(src)
    w, h, sensor_from = _sensor(reader, width, height)
    warm_up()  # kernel compile/cache load stays out of filter_s
    ldsi = Ldsi(params, w, h, split_polarity=split_polarity)
    outs: list[np.ndarray] = []
    filter_s = 0.0
    seen = 0
    for ev, advance in reader.chunks():
        _check_inside(ev, seen, w, h, Path(src))
        seen += ev.shape[0]
        t0 = time.perf_counter()
        outs.append(ldsi.process(ev))
        filter_s += time.perf_counter() - t0
        if progress is not None:
            progress(advance, reader.total)
    out = np.concatenate(outs) if outs else np.empty(0, EVENT_DTYPE)
    write_events(dst, out, w, h)
    stats = ldsi.stats
    return OfflineReport(str(src), str(dst), w, h, sensor_from, dataclasses.asdict(params),
                         stats.events_in, stats.events_out, reader.dropped,
                         {k: v for k, v in reader.skips.items() if v}, stats.border,
                         filter_s, time.perf_counter() - started)


# --- tracking a recording ---------------------------------------------------------------------

#: the camera node's batches: one per 1 ms of event time (the plant's tick)
TRACK_BATCH_US = 1000


@dataclass(frozen=True)
class TrackReport:
    input: str
    width: int
    height: int
    sensor_from: str
    ldsi: dict
    tracker: dict
    events_in: int
    events_out: int  # LDSI output
    hot_pixels: int
    dropped: int
    skips: dict
    duration_s: float
    positions: int  # on LDSI's output
    positions_raw: int  # on the events before LDSI (hot-pixel mask only)
    coverage: float  # share of the batches after the first position with a position <= 50 ms old
    coverage_raw: float
    agreement_px: dict  # LDSI track to the raw track at the LDSI track's stamps: p50 / p95
    filter_s: float

    @property
    def reduction(self) -> float:
        return 1.0 - self.events_out / self.events_in if self.events_in else 0.0

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["reduction"] = self.reduction
        return d


def _coverage(stamps: np.ndarray, batch_ends: np.ndarray, age_us: int = 50_000) -> float:
    """Share of the batch ends (after the first position) with a position at most age_us old."""
    if not len(stamps):
        return 0.0
    ends = batch_ends[batch_ends >= stamps[0]]
    if not len(ends):
        return 0.0
    k = np.searchsorted(stamps, ends, side="right") - 1
    return float(np.mean(ends - stamps[k] <= age_us))


def track_recording(src: str | Path, params: LdsiParams, tracker_params, *,
                    width: Optional[int] = None, height: Optional[int] = None,
                    hot_learn_ms: int = 2000, hot_min_hz: int = 10,
                    progress: Optional[Callable[[int, int], None]] = None
                    ) -> tuple[TrackReport, np.ndarray, np.ndarray]:
    """LDSI + tracker over a recording in the node's 1 ms batches, and the same tracker on the
    events before LDSI (hot-pixel mask only), to see whether the filter keeps the object.
    Returns the report and both tracks (POSITION_DTYPE)."""
    from appliances.cn_camera.hotpixel import HotPixelMask
    from appliances.cn_camera.tracker import POSITION_DTYPE, Tracker

    reader = open_events(src)
    w, h, sensor_from = _sensor(reader, width, height)
    warm_up()
    ldsi = Ldsi(params, w, h)
    hot = HotPixelMask(w, h, hot_learn_ms, hot_min_hz)
    tracker = Tracker(params=tracker_params)
    raw_tracker = Tracker(params=tracker_params)
    pos, pos_raw, ends = [], [], []
    filter_s, seen, t_first, t_last = 0.0, 0, None, None
    for ev, advance in reader.chunks():
        _check_inside(ev, seen, w, h, Path(src))
        seen += ev.shape[0]
        if ev.shape[0]:
            t_first = int(ev["t"][0]) if t_first is None else t_first
            t_last = int(ev["t"][-1])
            slot = ev["t"] // TRACK_BATCH_US
            cuts = np.flatnonzero(np.diff(slot)) + 1
            t0 = time.perf_counter()
            for b in np.split(ev, cuts):
                masked = hot(b)
                out = ldsi.process(masked)
                p = tracker.positions(out, masked)
                if len(p):
                    pos.append(p)
                q = raw_tracker.positions(masked)
                if len(q):
                    pos_raw.append(q)
                ends.append((int(b["t"][-1]) // TRACK_BATCH_US + 1) * TRACK_BATCH_US)
            filter_s += time.perf_counter() - t0
        if progress is not None:
            progress(advance, reader.total)
    empty = np.zeros(0, POSITION_DTYPE)
    track = np.concatenate(pos) if pos else empty
    track_raw = np.concatenate(pos_raw) if pos_raw else empty
    end_t = np.array(ends, np.int64)
    sub = tracker.subpixel
    agree: dict = {"p50": None, "p95": None}
    if len(track) and len(track_raw) > 1:
        kx, ky = ("cx", "cy") if sub else ("x", "y")
        rx = np.interp(track["t"], track_raw["t"], track_raw[kx].astype(float))
        ry = np.interp(track["t"], track_raw["t"], track_raw[ky].astype(float))
        d = np.hypot(track[kx] - rx, track[ky] - ry)
        agree = {"p50": float(np.percentile(d, 50)), "p95": float(np.percentile(d, 95))}
    st = ldsi.stats
    rep = TrackReport(
        str(src), w, h, sensor_from, dataclasses.asdict(params),
        dataclasses.asdict(tracker_params), st.events_in, st.events_out, hot.masked,
        reader.dropped, {k: v for k, v in reader.skips.items() if v},
        ((t_last - t_first) / 1e6) if t_first is not None else 0.0, len(track), len(track_raw),
        _coverage(track["t"], end_t), _coverage(track_raw["t"], end_t), agree, filter_s)
    return rep, track, track_raw


def write_track_csv(path: str | Path, track: np.ndarray, subpixel: bool) -> None:
    """t_us, x_px, y_px, neighbours: one row per position."""
    kx, ky = ("cx", "cy") if subpixel else ("x", "y")
    try:
        with open(path, "w", encoding="ascii") as fh:
            fh.write("t_us,x_px,y_px,neighbours\n")
            for t, x, y, n in zip(track["t"].tolist(), track[kx].tolist(), track[ky].tolist(),
                                  track["neighbours"].tolist()):
                fh.write(f"{t},{x:.3f},{y:.3f},{n}\n")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot write ({exc})") from None


def plot_track(path: str | Path, report: TrackReport, track: np.ndarray, track_raw: np.ndarray,
               subpixel: bool) -> None:
    """The track on the sensor and x, y over time, LDSI's beside the raw events'."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kx, ky = ("cx", "cy") if subpixel else ("x", "y")
    fig, ax = plt.subplots(1, 2, figsize=(13, 4.8))
    for tr, label, style in ((track_raw, "tracker on the raw events", ":"),
                             (track, "tracker on LDSI's output", "-")):
        if len(tr):
            ax[0].plot(tr[kx], tr[ky], style, lw=0.8, label=label)
            t = (tr["t"] - (track_raw["t"][0] if len(track_raw) else tr["t"][0])) / 1e6
            ax[1].plot(t, tr[kx], style, lw=0.8, label=f"x, {label}")
            ax[1].plot(t, tr[ky], style, lw=0.8, label=f"y, {label}")
    ax[0].set(xlim=(0, report.width), ylim=(report.height, 0), aspect="equal", xlabel="x (px)",
              ylabel="y (px)", title=f"{Path(report.input).name}: {report.positions} positions")
    ax[0].legend(fontsize=8)
    ax[1].set(xlabel="time (s)", ylabel="px",
              title=f"LDSI kept {100 * (1 - report.reduction):.1f} % of the events")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
