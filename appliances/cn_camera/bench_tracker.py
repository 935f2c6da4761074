"""`eplcell bench tracker REC.npz`: the camera node's chain on a recording of the cell, to truth.

Input: an `eplcell record` file of a running cell (events and the plant's ground truth). The
events go through the chain as the camera node runs it, in batches as the plant sends them, in
four variants, so the effect of each of our additions to the paper's tracker is measured:

- paper: LDSI (a preset) -> the paper's tracker (every window, the winner's address);
- + mask: the hot-pixel mask in front of LDSI;
- + gate: and the neighbour gate (no position from a window of noise);
- node: and the centroid, i.e. the camera node's defaults (OD 0x2023-0x2026).

Per variant: LDSI output events, positions, positions per second while the ball is still (speed
below 5 mm/s: the event camera sees nothing then, so every position is noise), and the error of
the positions to the true ball centre on the sensor (px) while it moves, p50 / p95 / max.
"""
from __future__ import annotations

import json

import click
import numpy as np

from appliances.cn_camera import params as P
from appliances.cn_camera.hotpixel import HotPixelMask
from appliances.cn_camera.ldsi import Ldsi
from appliances.cn_camera.presets import PRESETS
from appliances.cn_camera.tracker import Tracker, TrackerParams

BATCH_US = 1000  # the plant's tick: one zenoh sample of events
STILL_MM_S = 5.0


def _batches(ev: np.ndarray) -> list[np.ndarray]:
    t = ev["t"]
    edges = np.flatnonzero(np.diff(t // BATCH_US)) + 1
    return np.split(ev, edges)


def run_variant(ev: np.ndarray, truth: np.ndarray, preset: str, *, mask: bool, gate: bool,
                centroid: bool) -> dict:
    node = TrackerParams()
    tracker = Tracker(node.window, node.radius, node.min_neighbours if gate else 0,
                      node.centroid if centroid else 0)
    ldsi = Ldsi(PRESETS[preset], 128, 128)
    hot = HotPixelMask(128, 128, P.HOT_LEARN_MS, P.HOT_MIN_HZ) if mask else None
    n_out, pos = 0, []
    for b in _batches(ev):
        out = ldsi.process(hot(b) if hot is not None else b)
        n_out += len(out)
        p = tracker.positions(out)
        if len(p):
            pos.append(p)
    p = np.concatenate(pos) if pos else np.zeros(0, dtype=[("t", "<i8"), ("cx", "<f4"),
                                                             ("cy", "<f4")])
    tt = truth["t_ns"] // 1000
    i = np.clip(np.searchsorted(tt, p["t"]), 0, len(truth) - 1)
    speed = np.hypot(truth["ball_vx_mm_s"], truth["ball_vy_mm_s"])
    still = speed[i] < STILL_MM_S
    still_s = float(np.count_nonzero(speed < STILL_MM_S)) * float(np.median(np.diff(tt))) / 1e6
    err = np.hypot(p["cx"] - truth["ball_u_px"][i], p["cy"] - truth["ball_v_px"][i])[~still]
    q = (lambda a: [float(x) for x in np.percentile(a, [50, 95, 100])]) if len(err) else (
        lambda a: [None, None, None])
    e50, e95, emax = q(err)
    return {"ldsi_out": int(n_out), "positions": int(len(p)),
            "positions_per_s_still": float(np.count_nonzero(still) / still_s) if still_s else None,
            "error_px_moving": {"p50": e50, "p95": e95, "max": emax},
            "hot_pixels": None if hot is None else hot.hot_pixels}


VARIANTS = (("paper", False, False, False), ("+ mask", True, False, False),
            ("+ gate", True, True, False), ("node", True, True, True))


@click.command()
@click.argument("recording", type=click.Path(exists=True, dir_okay=False))
@click.option("--preset", type=click.Choice(list(PRESETS)), default="medium", show_default=True)
@click.option("--json", "as_json", is_flag=True)
def command(recording: str, preset: str, as_json: bool) -> None:
    """The camera node's chain on an `eplcell record` file, each addition to the paper's tracker
    in turn, against the plant's ground truth."""
    try:
        d = np.load(recording)
        ev, truth = d["events"], d["truth"]
    except (OSError, KeyError, ValueError) as exc:
        raise click.BadParameter(f"{recording}: not an eplcell record file with events and "
                                 f"truth ({exc})", param_hint="RECORDING") from None
    if not len(ev) or not len(truth):
        raise click.BadParameter(f"{recording}: no events or no truth", param_hint="RECORDING")
    rows = {name: run_variant(ev, truth, preset, mask=m, gate=g, centroid=c)
            for name, m, g, c in VARIANTS}
    speed = np.hypot(truth["ball_vx_mm_s"], truth["ball_vy_mm_s"])
    head = {"recording": recording, "preset": preset, "events": int(len(ev)),
            "duration_s": float((ev["t"][-1] - ev["t"][0]) / 1e6),
            "ball_still_share": float(np.mean(speed < STILL_MM_S))}
    if as_json:
        click.echo(json.dumps({**head, "variants": rows}, indent=2))
        return
    click.echo(f"{recording}: {head['events']:,} events, {head['duration_s']:.1f} s, ball still "
               f"{100 * head['ball_still_share']:.0f} % of the time, preset {preset}")
    click.echo(f"  {'variant':8s} {'LDSI out':>9s} {'positions':>10s} {'pos/s still':>12s} "
               f"{'err p50':>8s} {'p95':>6s} {'max':>6s}  (px, ball moving)")
    for name, r in rows.items():
        e = r["error_px_moving"]
        f = (lambda v: f"{v:.1f}" if v is not None else "-")
        click.echo(f"  {name:8s} {r['ldsi_out']:9d} {r['positions']:10d} "
                   f"{f(r['positions_per_s_still']):>12s} {f(e['p50']):>8s} {f(e['p95']):>6s} "
                   f"{f(e['max']):>6s}")
    if rows["node"]["hot_pixels"] is not None:
        click.echo(f"  hot pixels masked: {rows['node']['hot_pixels']}")
