"""`eplcell bench rests REC.npz …`: where the camera node's chain leaves the ball each time it rests.

A run's still-ball error is, in practice, one rest's (the longest), so the spread between runs is
the spread of the error per rest; this counts it over many recordings (`eplcell record`, with the
plant's truth). Per recording: the node's chain with its dictionary's defaults (mask, LDSI preset,
fresh tracker; appliances.cn_camera.bench_tracker.chain_positions); per rest (the ball below
5 mm/s for at least MIN_REST_S, after the mask's learning): the position held at its end, brought
onto the table as the panel brings it (``onto_table``: an estimate past a wall is put at the
wall), against the ball there; and that error's part along the ball's last roll (negative:
behind). docs/bench_ldsi.md, "What is left of the still error, stop by stop".
"""
from __future__ import annotations

import json

import click
import numpy as np

#: a rest: the ball slower than STILL_MM_S for at least this long
MIN_REST_S = 0.3
#: the ball's speed this long before a rest gives the direction of its last roll
ROLL_BEFORE_S = 0.05


def rest_errors(ev: np.ndarray, truth: np.ndarray, preset: str = "medium") -> np.ndarray:
    """Per rest: [error of the held position after onto_table (mm), its part along the last roll
    (mm), the rest's length (s)]."""
    from appliances.cn_camera import params as P
    from appliances.cn_camera.bench_tracker import (STILL_FROM_S, STILL_MM_S, chain_positions)
    from appliances.cn_camera.hotpixel import HotPixelMask
    from appliances.cn_camera.tracker import Tracker, TrackerParams
    from appliances.common.geometry import BALL_RADIUS_MM, EVENT_CAMERA
    from appliances.mn_panel.control import onto_table

    tracker = Tracker(params=TrackerParams())
    hot = HotPixelMask(128, 128, P.HOT_LEARN_MS, P.HOT_MIN_HZ)
    p, _, _ = chain_positions(ev, preset, tracker, hot)
    tt = (truth["t_ns"] // 1000).astype(np.float64)
    speed = np.hypot(truth["ball_vx_mm_s"], truth["ball_vy_mm_s"])
    step_s = float(np.median(np.diff(tt))) / 1e6
    still = np.flatnonzero((speed < STILL_MM_S) & (tt >= tt[0] + STILL_FROM_S * 1e6))
    rows = []
    if not len(still) or not len(p):
        return np.zeros((0, 3))
    gaps = np.flatnonzero(np.diff(still) > 1)
    for s, e in zip(np.r_[still[0], still[gaps + 1]], np.r_[still[gaps], still[-1]]):
        length = (tt[e] - tt[s]) / 1e6
        k = int(np.searchsorted(p["t"], tt[e], side="right")) - 1
        if length < MIN_REST_S or k < 0:
            continue
        mx, my = EVENT_CAMERA.pixel_to_table(float(p["cx"][k]), float(p["cy"][k]), BALL_RADIUS_MM)
        x, y = onto_table(float(mx), float(my))
        dx, dy = x - truth["ball_x_mm"][e], y - truth["ball_y_mm"][e]
        j = max(s - int(round(ROLL_BEFORE_S / step_s)), 0)
        vx, vy = truth["ball_vx_mm_s"][j], truth["ball_vy_mm_s"][j]
        along = (dx * vx + dy * vy) / max(float(np.hypot(vx, vy)), 1e-9)
        rows.append((float(np.hypot(dx, dy)), float(along), length))
    return np.array(rows).reshape(-1, 3)


@click.command()
@click.argument("recordings", nargs=-1, required=True,
                type=click.Path(exists=True, dir_okay=False))
@click.option("--preset", type=click.Choice(["low", "medium", "high"]), default="medium",
              show_default=True)
@click.option("--json", "as_json", is_flag=True)
def command(recordings: tuple[str, ...], preset: str, as_json: bool) -> None:
    """The position the camera node's chain holds at each rest of the ball, over recordings."""
    from appliances.cn_camera.bench_tracker import load_recording

    r = np.concatenate([rest_errors(*load_recording(rec, "RECORDINGS"), preset)
                        for rec in recordings])
    if not len(r):
        raise click.ClickException("no rest of the ball in these recordings")
    err, along = r[:, 0], r[:, 1]
    out = {"recordings": len(recordings), "rests": int(len(r)), "preset": preset,
           "held_mm": {"p50": float(np.median(err)), "p90": float(np.percentile(err, 90)),
                       "max": float(err.max()), "over_3mm": int(np.count_nonzero(err > 3.0))},
           "along_roll_mm": {"mean": float(along.mean()), "p10": float(np.percentile(along, 10)),
                             "p90": float(np.percentile(along, 90))}}
    if as_json:
        click.echo(json.dumps(out, indent=2))
        return
    h, a = out["held_mm"], out["along_roll_mm"]
    click.echo(f"{out['rests']} rests in {out['recordings']} recordings (preset {preset}): held "
               f"p50 {h['p50']:.2f} / p90 {h['p90']:.2f} / max {h['max']:.2f} mm, "
               f"{h['over_3mm']} over 3 mm; along the last roll mean {a['mean']:+.2f} mm "
               f"(p10 {a['p10']:+.2f}, p90 {a['p90']:+.2f})")
