"""`eplcell bench tracker REC.npz`: the camera node's chain on a recording of the cell, to truth.

Input: an `eplcell record` file of a running cell (or `eplcell record --offline`: events and the
plant's ground truth). The events go through the chain as the camera node runs it, in batches as
the plant sends them (1 ms), in six variants, so the effect of each addition to the paper's
tracker is measured:

- paper: LDSI (a preset) -> the paper's tracker (every window, the winner's address);
- + mask: the hot-pixel mask in front of LDSI;
- + gate: and the neighbour gate (no position from a window of noise);
- + centroid: and the centroid (Tracker_Mode_U8 = 0 with the other entries at their defaults);
- fresh: the fresh mode (sliding window bounded in count and time, recency weights), centroid;
- fresh + fit: and the circle fit with its still-ball seed (the node's default: Tracker_Mode_U8 =
  1, the other OD entries at their defaults).

Both fresh variants get each batch's events before LDSI too (after the mask, where there is
one), as the node does, for the slowing ball (Tracker_RawMinNeighbours_U8).

Per variant: LDSI output events; positions; positions per second while the ball is still (speed
below 5 mm/s: the event camera sees nothing then, so a new position is noise); the error of the
positions to the true ball centre at their stamp (truth interpolated), in px on the sensor and
in mm on the table, while the ball moves faster than 50 mm/s; the error of the position held
while the ball is still (the last one stamped before each truth sample, after the mask's
learning); the positions more than FAR_PX off at any speed after the mask's learning (the
outliers a robot would jump to: each is a tracker failure, not scatter); and the tracker's share
of the latency, the age of each position's stamp at the end of the batch that gave it (the CN
sends it from then on).
"""
from __future__ import annotations

import json

import click
import numpy as np

from appliances.cn_camera import params as P
from appliances.cn_camera.hotpixel import HotPixelMask
from appliances.cn_camera.ldsi import Ldsi
from appliances.cn_camera.presets import PRESETS
from appliances.cn_camera.tracker import POSITION_DTYPE, Tracker, TrackerParams
from appliances.common.geometry import BALL_RADIUS_MM, EVENT_CAMERA

BATCH_US = 1000  # the plant's tick: one zenoh sample of events
STILL_MM_S = 5.0


def _batches(ev: np.ndarray) -> list[np.ndarray]:
    t = ev["t"]
    edges = np.flatnonzero(np.diff(t // BATCH_US)) + 1
    return np.split(ev, edges)


MOVING_MM_S = 50.0
#: the centroid radius of the paper-window variant (the node's default) and of the fresh ones
#: (the ball's diameter + 3 px, which the circle fit takes anyway)
FORMER_CENTROID_PX, FRESH_CENTROID_PX = 12, 16
#: the still-ball error is scored after the hot-pixel mask's learning (and the path's start)
STILL_FROM_S = 3.0
#: a position this far from the ball's centre (px; ~16 mm, most of a ball radius) is an outlier
FAR_PX = 5.0


def _q(a: np.ndarray, qs=(50, 95, 100)) -> list[float | None]:
    return [float(x) for x in np.percentile(a, qs)] if len(a) else [None] * len(qs)


def load_recording(path: str, param_hint: str) -> tuple[np.ndarray, np.ndarray]:
    """The events and the plant's truth of an `eplcell record` file; a one-line usage error
    (exit 2) for anything else."""
    try:
        d = np.load(path)
        ev, truth = d["events"], d["truth"]
    except (OSError, KeyError, ValueError) as exc:
        raise click.BadParameter(f"{path}: not an eplcell record file with events and truth "
                                 f"({exc})", param_hint=param_hint) from None
    if not len(ev) or not len(truth):
        raise click.BadParameter(f"{path}: no events or no truth", param_hint=param_hint)
    return ev, truth


def chain_positions(ev: np.ndarray, preset: str, tracker: Tracker,
                    hot: HotPixelMask | None) -> tuple[np.ndarray, np.ndarray, int]:
    """The camera node's chain over a recording in the plant's 1-ms batches: the mask (if any),
    LDSI, the tracker (given each batch before LDSI too, for the slowing ball). Returns the
    positions (POSITION_DTYPE), the end of the batch that gave each (µs), LDSI's output count."""
    ldsi = Ldsi(PRESETS[preset], 128, 128)
    n_out, pos, ends = 0, [], []
    for b in _batches(ev):
        seen = hot(b) if hot is not None else b
        out = ldsi.process(seen)
        n_out += len(out)
        p = tracker.positions(out, seen)
        if len(p):
            pos.append(p)
            ends.append(np.full(len(p), (int(b["t"][-1]) // BATCH_US + 1) * BATCH_US))
    p = np.concatenate(pos) if pos else np.zeros(0, dtype=POSITION_DTYPE)
    end = np.concatenate(ends) if ends else np.zeros(0, np.int64)
    return p, end, n_out


def run_variant(ev: np.ndarray, truth: np.ndarray, preset: str, *, mask: bool, gate: bool,
                centroid: bool, fresh: bool = False, fit: bool = False) -> dict:
    node = TrackerParams()
    if fresh:
        params = node.replace(mode=1, ball_radius16=node.ball_radius16 if fit else 0,
                              min_neighbours=node.min_neighbours if gate else 0,
                              centroid=FRESH_CENTROID_PX)
    else:
        params = node.replace(mode=0, min_neighbours=node.min_neighbours if gate else 0,
                              centroid=FORMER_CENTROID_PX if centroid else 0)
    tracker = Tracker(params=params)
    hot = HotPixelMask(128, 128, P.HOT_LEARN_MS, P.HOT_MIN_HZ) if mask else None
    p, end, n_out = chain_positions(ev, preset, tracker, hot)
    tt = (truth["t_ns"] // 1000).astype(np.float64)
    speed = np.hypot(truth["ball_vx_mm_s"], truth["ball_vy_mm_s"])
    sp = np.interp(p["t"], tt, speed)
    u = np.interp(p["t"], tt, truth["ball_u_px"])
    v = np.interp(p["t"], tt, truth["ball_v_px"])
    bx = np.interp(p["t"], tt, truth["ball_x_mm"])
    by = np.interp(p["t"], tt, truth["ball_y_mm"])
    px, py = (p["cx"], p["cy"]) if tracker.subpixel else (p["x"], p["y"])
    mx, my = EVENT_CAMERA.pixel_to_table(np.asarray(px, float), np.asarray(py, float),
                                         BALL_RADIUS_MM)
    still = sp < STILL_MM_S
    moving = sp > MOVING_MM_S
    still_s = float(np.count_nonzero(speed < STILL_MM_S)) * float(np.median(np.diff(tt))) / 1e6
    off_px = np.hypot(px - u, py - v)
    err_px = off_px[moving]
    far = int(np.count_nonzero((off_px > FAR_PX) & (p["t"] >= tt[0] + STILL_FROM_S * 1e6)))
    err_mm = np.hypot(mx - bx, my - by)[moving]
    # the position held while the ball is still: the last one stamped before each sample
    rest = (speed < STILL_MM_S) & (tt >= tt[0] + STILL_FROM_S * 1e6)
    k = np.searchsorted(p["t"], tt[rest], side="right") - 1
    ok = k >= 0
    held = np.hypot(mx[k[ok]] - truth["ball_x_mm"][rest][ok],
                    my[k[ok]] - truth["ball_y_mm"][rest][ok])
    age_ms = (end - p["t"])[moving] / 1000
    e50, e95, emax = _q(err_px)
    m50, m95, mmax = _q(err_mm)
    h50, h95, _ = _q(held)
    a50, a99, amax = _q(age_ms, (50, 99, 100))
    return {"ldsi_out": int(n_out), "positions": int(len(p)),
            "positions_per_s_still": float(np.count_nonzero(still) / still_s) if still_s else None,
            "error_px_moving": {"p50": e50, "p95": e95, "max": emax},
            "error_mm_moving": {"p50": m50, "p95": m95, "max": mmax},
            "error_mm_still_held": {"p50": h50, "p95": h95, "n": int(ok.sum())},
            "positions_far_off": far,
            "stamp_age_ms_moving": {"p50": a50, "p99": a99, "max": amax},
            "hot_pixels": None if hot is None else hot.hot_pixels}


#: name, mask, gate, centroid, fresh, fit
VARIANTS = (("paper", False, False, False, False, False),
            ("+ mask", True, False, False, False, False),
            ("+ gate", True, True, False, False, False),
            ("+ centroid", True, True, True, False, False),
            ("fresh", True, True, True, True, False),
            ("fresh + fit", True, True, True, True, True))


@click.command()
@click.argument("recording", type=click.Path(exists=True, dir_okay=False))
@click.option("--preset", type=click.Choice(list(PRESETS)), default="medium", show_default=True)
@click.option("--json", "as_json", is_flag=True)
def command(recording: str, preset: str, as_json: bool) -> None:
    """The camera node's chain on an `eplcell record` file, each addition to the paper's tracker
    in turn, against the plant's ground truth."""
    ev, truth = load_recording(recording, "RECORDING")
    rows = {name: run_variant(ev, truth, preset, mask=m, gate=g, centroid=c, fresh=f, fit=ft)
            for name, m, g, c, f, ft in VARIANTS}
    speed = np.hypot(truth["ball_vx_mm_s"], truth["ball_vy_mm_s"])
    head = {"recording": recording, "preset": preset, "events": int(len(ev)),
            "duration_s": float((ev["t"][-1] - ev["t"][0]) / 1e6),
            "ball_still_share": float(np.mean(speed < STILL_MM_S))}
    if as_json:
        click.echo(json.dumps({**head, "variants": rows}, indent=2))
        return
    click.echo(f"{recording}: {head['events']:,} events, {head['duration_s']:.1f} s, ball still "
               f"{100 * head['ball_still_share']:.0f} % of the time, preset {preset}")
    f = (lambda v, fmt="{:.1f}": fmt.format(v) if v is not None else "-")
    click.echo(f"  {'variant':11s} {'LDSI out':>9s} {'positions':>9s} {'pos/s still':>11s} "
               f"{'moving px p50/p95':>17s} {'mm p50/p95':>11s} {'still mm p50/p95':>16s} "
               f"{'stamp age ms p50/p99':>20s} {f'> {FAR_PX:g} px off':>10s}")
    for name, r in rows.items():
        e, m, h, a = (r["error_px_moving"], r["error_mm_moving"], r["error_mm_still_held"],
                      r["stamp_age_ms_moving"])
        click.echo(f"  {name:11s} {r['ldsi_out']:9d} {r['positions']:9d} "
                   f"{f(r['positions_per_s_still']):>11s} "
                   f"{f(e['p50'], '{:.2f}') + ' / ' + f(e['p95'], '{:.2f}'):>17s} "
                   f"{f(m['p50']) + ' / ' + f(m['p95']):>11s} "
                   f"{f(h['p50']) + ' / ' + f(h['p95']):>16s} "
                   f"{f(a['p50'], '{:.2f}') + ' / ' + f(a['p99'], '{:.2f}'):>20s} "
                   f"{r['positions_far_off']:10d}")
    if rows["fresh + fit"]["hot_pixels"] is not None:
        click.echo(f"  hot pixels masked: {rows['fresh + fit']['hot_pixels']}")
