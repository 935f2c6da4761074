"""`eplcell bench motion RUN --capture seg.pcap`: the panel's set-point generator on the estimates a
cell run really delivered.

The camera CN's PRes carries every estimate (stamp, ball position in 1/16 px, valid), so a run's
segment capture holds the whole stream the panel took in. Replayed through the panel's
conversion to table mm (calibration, ``onto_table``) and its set-point generator at the times the
PRes were on the wire, one step a millisecond, the set positions (forward kinematics) are scored
against the run's ground truth (``score.npz``) as the report scores the arm. The generator is the
only thing between that stream and the arm, so the replay gives the run's own still-ball error
(docs/bench_ldsi.md, "Sixteen runs at high speed") and compares two generators on one stream,
free of the spread between runs. It ignores the drive's following (the arm is taken to be on its
set position) and the cycle's jitter.
"""
from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np

ESTIMATE_DTYPE = np.dtype([("t_ns", "i8"), ("stamp", "i8"), ("x_mm", "f8"), ("y_mm", "f8")])
#: the report's split of the error (eplcell.report: moving > 50 mm/s, still < 5 mm/s)
MOVING_MM_S, STILL_MM_S = 50.0, 5.0


def camera_estimates(pcap: Path) -> np.ndarray:
    """Each new estimate in the camera CN's PRes (valid, a stamp not seen before) as the panel
    converts it: capture time (ns), stamp (ns), table mm."""
    from appliances.cn_camera.process_data import BALL_SCALE, LAYOUT
    from appliances.mn_panel.calibration import PixelToTable
    from epl.constants import NODE_CAMERA
    from appliances.mn_panel.control import onto_table
    from epltools.pcap import read_pcap

    offsets, off = {}, 0
    for v in LAYOUT.tpdo:
        offsets[v.name] = off
        off += v.data_type.bits // 8
    o_stamp, o_x, o_y = offsets["BallStamp_U64"], offsets["BallX_I32"], offsets["BallY_I32"]
    o_valid = offsets["BallValid_U8"]
    p2t = PixelToTable.for_camera()
    out, last = [], 0
    with open(pcap, "rb") as f:
        for rec in read_pcap(f):
            d = rec.data
            # Ethernet 14, then PRes (0x04) from the camera; payload from octet 10 (DS 301)
            if len(d) < 24 + off or d[12:14] != b"\x88\xab" or d[14] & 0x7F != 0x04 \
                    or d[16] != NODE_CAMERA:
                continue
            pl = d[24:]
            stamp = int.from_bytes(pl[o_stamp:o_stamp + 8], "little")
            if not pl[o_valid] or not stamp or stamp == last:
                continue
            last = stamp
            u = int.from_bytes(pl[o_x:o_x + 4], "little", signed=True) / BALL_SCALE
            v = int.from_bytes(pl[o_y:o_y + 4], "little", signed=True) / BALL_SCALE
            x, y = onto_table(*p2t(u, v))
            out.append((rec.t_ns, stamp, float(x), float(y)))
    return np.array(out, dtype=ESTIMATE_DTYPE)


def replay(estimates: np.ndarray, truth: np.ndarray, settle_s: float = 5.0) -> dict:
    """The set positions the generator makes of ``estimates`` (taken at their capture time),
    against the ball in ``truth``, from ``settle_s`` after the first truth record on: the
    error's p50 / p95 (mm) while the ball moves and while it lies still."""
    from appliances.common.geometry import BALL_RADIUS_MM, TABLE_X_MM, TABLE_Y_MM
    from appliances.mn_panel.control import SAMPLES
    from appliances.mn_panel.kinematics import Kinematics
    from appliances.mn_panel.motion import SetpointGenerator
    from appliances.mn_panel.objects import Source

    if truth.size == 0 or estimates.size == 0:
        raise ValueError("no truth or no estimates to replay")
    kin, r = Kinematics(), BALL_RADIUS_MM
    gen = SetpointGenerator(kin, bounds=(r, TABLE_X_MM - r, r, TABLE_Y_MM - r))
    scatter, period, measured = SAMPLES[Source.EVENT]
    t0 = int(truth["t_ns"][0])
    t_truth = (truth["t_ns"] - t0) / 1e9
    arrival = (estimates["t_ns"] - t0) / 1e9
    steps = np.arange(max(float(arrival[0]), settle_s), float(t_truth[-1]), 0.001)
    pos = np.empty((len(steps), 2))
    i, started = 0, False
    for n, t in enumerate(steps):
        while i < len(arrival) and arrival[i] <= t:
            x, y = float(estimates["x_mm"][i]), float(estimates["y_mm"][i])
            i += 1
            try:
                joints = kin.inverse(x, y)
            except ValueError:  # the panel counts it out of the workspace and goes on
                continue
            if not started:  # the arm starts on the first estimate
                gen.hold_axis(0, joints[0])
                gen.hold_axis(1, joints[1])
                started = True
            gen.sample(x, y, joints, scatter, max(period, 0.001), measured)
        pos[n] = kin.forward(*gen.step(0.001, 0.001))
    k = np.clip(np.searchsorted(t_truth, steps), 0, len(t_truth) - 1)
    err = np.hypot(pos[:, 0] - truth["ball_x_mm"][k], pos[:, 1] - truth["ball_y_mm"][k])
    speed = np.hypot(truth["ball_vx_mm_s"][k], truth["ball_vy_mm_s"][k])
    out = {"estimates": int(estimates.size), "steps": int(len(steps))}
    for name, sel in (("moving", speed > MOVING_MM_S), ("still", speed < STILL_MM_S)):
        e = err[sel]
        out[name] = ({"n": int(e.size), "p50": float(np.percentile(e, 50)),
                      "p95": float(np.percentile(e, 95))} if e.size else {"n": 0})
    return out


@click.command()
@click.argument("run", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--capture", "pcap", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              required=True, help="the run's segment capture (`eplcell up --capture`)")
@click.option("--json", "as_json", is_flag=True)
def command(run: Path, pcap: Path, as_json: bool) -> None:
    """The panel's set-point generator on a run's captured camera estimates, against its truth."""
    try:
        truth = np.load(run / "score.npz")["truth"]
    except (OSError, KeyError, ValueError) as exc:
        raise click.ClickException(f"{run}: no score.npz with the run's truth ({exc})") from None
    try:
        est = camera_estimates(pcap)
        result = replay(est, truth)
    except ValueError as exc:
        raise click.ClickException(f"{pcap}: {exc}") from None
    try:
        cell = json.loads((run / "report.json").read_text())["tracking_error_by_motion_mm"]
    except (OSError, KeyError, ValueError):
        cell = None
    if as_json:
        click.echo(json.dumps({"replay": result, "cell": cell}, indent=2))
        return

    def f(d: dict | None, q: str) -> str:
        return f"{d[q]:.2f}" if d and q in d else "-"

    click.echo(f"{pcap}: {result['estimates']} estimates, {result['steps']} steps of 1 ms")
    for name in ("moving", "still"):
        rep = result[name]
        c = cell.get(name) if cell else None
        click.echo(f"  ball {name:6s} p50 / p95 mm  replay {f(rep, 'p50')} / {f(rep, 'p95')}"
                   f"   the run's report {f(c, 'p50')} / {f(c, 'p95')}")
