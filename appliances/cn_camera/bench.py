"""`eplcell bench ldsi`: LDSI throughput and filtering quality, against dv-processing's BAF.

Throughput: the same few million plant-like events (synthetic.py, 1 Hz/pixel noise) through
each LDSI preset and through `dv.noise.BackgroundActivityNoiseFilter` (C++). The numba kernel is
compiled before timing; dv's EventStore is built once, outside the timed region (dv-processing
2.0 has no bulk numpy constructor). The filters run in --repeat interleaved rounds (each filter
once per round); each figure is the median over the rounds, in wall-clock and in thread-CPU
time (the CPU figure is the fairer one on a shared machine), and the LDSI / BAF ratio is the
median of the per-round ratios.

Quality, per noise level: events kept (out/in), signal kept and noise kept (ROC terms: the
share of BALL / NOISE input events that caused at least one output event), precision (share of
outputs caused by BALL events); BAF with its time window bisected until it keeps the same share
of events as the LDSI preset; and the tracker's error (px, to the true ball centre) on LDSI, BAF
and unfiltered events.
"""
from __future__ import annotations

import datetime
import json
import statistics
import time
from dataclasses import asdict, dataclass

import click
import numba
import numpy as np

from appliances.cn_camera.ldsi import Ldsi, warm_up
from appliances.cn_camera.presets import PRESETS, SENSOR_PRESETS, presets_for
from appliances.cn_camera.synthetic import BallScene, SceneData, generate
from appliances.cn_camera.tracker import Tracker
from appliances.common.events import EventLabel
from appliances.common.recordings import from_dv_store, to_dv_store

#: ball + noise event rate of the default scene at 1 Hz/pixel, to size it for --events
_EVENTS_PER_S_AT_1HZ = 39_500


def _timed(fn) -> tuple[float, float]:
    w0, c0 = time.perf_counter(), time.thread_time()
    fn()
    return time.perf_counter() - w0, time.thread_time() - c0


@dataclass(frozen=True)
class Rate:
    name: str
    events: int
    wall_meps: float  # median, million events per second
    cpu_meps: float
    wall_min_meps: float
    wall_max_meps: float
    events_out: int


def _rate(name: str, n: int, runs: list[tuple[float, float]], out: int) -> Rate:
    wall = [n / w / 1e6 for w, _ in runs]
    cpu = [n / c / 1e6 for _, c in runs if c > 0]
    return Rate(name, n, statistics.median(wall), statistics.median(cpu) if cpu else 0.0,
                min(wall), max(wall), out)


def baf(store, width: int, height: int, window_us: float):
    import dv_processing as dv

    f = dv.noise.BackgroundActivityNoiseFilter(
        (width, height), datetime.timedelta(microseconds=max(float(window_us), 1.0)))
    f.accept(store)
    return f.generateEvents()


def throughput(events: int, repeat: int, seed: int) -> dict:
    duration = max(events / _EVENTS_PER_S_AT_1HZ, 1.0)
    scene = generate(BallScene(duration_s=duration, noise_hz=1.0, seed=seed))
    ev = scene.events
    n = ev.shape[0]
    warm_up()
    # the CN's way: one call per 1 ms of events
    edges = np.searchsorted(ev["t"], np.arange(ev["t"][0], ev["t"][-1] + 1000, 1000))
    batches = np.split(ev, edges[1:-1])
    t0 = time.perf_counter()
    store = to_dv_store(ev)
    build_s = time.perf_counter() - t0

    def ldsi_run(params):
        return lambda: len(Ldsi(params).process(ev))

    def ldsi_batched(params):
        def run():
            f = Ldsi(params)
            for b in batches:
                f.process(b)
            return f.stats.events_out
        return run

    runners = {f"ldsi-{name}": ldsi_run(params) for name, params in PRESETS.items()}
    runners["ldsi-medium-1ms-batches"] = ldsi_batched(PRESETS["medium"])
    for window in (2000, 10000):
        runners[f"dv-baf-{window // 1000}ms"] = (
            lambda w=window: baf(store, 128, 128, w).size())
    for run in runners.values():  # compile / warm caches outside the timed rounds
        run()
    # interleaved rounds: every filter once per round, so a neighbour's load on the shared
    # machine lands on all of them alike, and each round gives one LDSI / BAF ratio
    runs: dict[str, list[tuple[float, float]]] = {name: [] for name in runners}
    outs: dict[str, int] = {}
    for _ in range(repeat):
        for name, run in runners.items():
            holder = {}
            runs[name].append(_timed(lambda: holder.setdefault("o", run())))
            outs[name] = holder["o"]
    rates = [_rate(name, n, runs[name], outs[name]) for name in runners]
    baf_cpu = [c for _, c in runs["dv-baf-2ms"]]
    ratios = {p: statistics.median(b / c for (_, c), b in zip(runs[f"ldsi-{p}"], baf_cpu))
              for p in PRESETS}
    per_call = [c / len(batches) * 1e6 for _, c in runs["ldsi-medium-1ms-batches"]]
    return {"events": n, "scene_s": round(duration, 1), "dv_store_build_meps": n / build_s / 1e6,
            "rates": [asdict(r) for r in rates], "ldsi_over_baf_cpu": ratios,
            "batches_1ms": len(batches), "us_per_1ms_call_cpu": statistics.median(per_call)}


@numba.njit(cache=True)
def _match_subsequence(src_t, src_x, src_y, out_t, out_x, out_y):
    """Index into src of each out event (out is an ordered subsequence of src)."""
    idx = np.empty(out_t.shape[0], np.int64)
    i = 0
    for j in range(out_t.shape[0]):
        while not (src_t[i] == out_t[j] and src_x[i] == out_x[j] and src_y[i] == out_y[j]):
            i += 1
        idx[j] = i
        i += 1
    return idx


def _roc(scene: SceneData, src: np.ndarray, n_out: int) -> dict:
    passed = np.zeros(scene.events.shape[0], bool)
    passed[src] = True
    ball = scene.labels == EventLabel.BALL
    noise = scene.labels == EventLabel.NOISE
    return {"kept": n_out / scene.events.shape[0],
            "signal_kept": float(passed[ball].mean()),
            "noise_kept": float(passed[noise].mean()) if noise.any() else 0.0,
            "precision": float(np.mean(scene.labels[src] == EventLabel.BALL)) if n_out else 0.0}


def _track_error(scene: SceneData, events: np.ndarray) -> dict:
    pos = Tracker(window=20, radius=3).positions(events)
    if pos.shape[0] == 0:
        return {"positions": 0}
    centre = scene.centre_at(pos["t"])
    err = np.hypot(pos["x"] - centre[:, 0], pos["y"] - centre[:, 1])
    return {"positions": int(pos.shape[0]), "mean_px": float(err.mean()),
            "std_px": float(err.std()), "median_px": float(np.median(err)),
            "p95_px": float(np.percentile(err, 95))}


def _baf_matched(scene: SceneData, store, target_kept: float) -> tuple[float, np.ndarray]:
    """Bisect BAF's window (log scale, 1 µs .. 10 s) to keep target_kept of the events."""
    ev = scene.events
    lo, hi = 0.0, 7.0  # log10 µs
    best = None
    for _ in range(22):
        mid = (lo + hi) / 2
        out = from_dv_store(baf(store, 128, 128, 10 ** mid))
        kept = out.shape[0] / ev.shape[0]
        if best is None or abs(kept - target_kept) < abs(best[2] - target_kept):
            best = (10 ** mid, out, kept)
        if kept < target_kept:
            lo = mid
        else:
            hi = mid
    window, out, _ = best
    src = _match_subsequence(ev["t"], ev["x"], ev["y"], out["t"], out["x"], out["y"])
    return window, src


def quality(noise_levels: list[float], duration_s: float, seed: int) -> list[dict]:
    rows = []
    for hz in noise_levels:
        scene = generate(BallScene(duration_s=duration_s, noise_hz=hz, seed=seed))
        store = to_dv_store(scene.events)
        row = {"noise_hz": hz, "events": int(scene.events.shape[0]),
               "unfiltered_track": _track_error(scene, scene.events), "presets": {}}
        for name, params in PRESETS.items():
            out, src = Ldsi(params).process_with_source(scene.events)
            ldsi = _roc(scene, src, out.shape[0])
            ldsi["track"] = _track_error(scene, out)
            window, bsrc = _baf_matched(scene, store, ldsi["kept"])
            b = _roc(scene, bsrc, bsrc.shape[0])
            b["window_us"] = window
            b["track"] = _track_error(scene, scene.events[bsrc])
            row["presets"][name] = {"ldsi": ldsi, "baf": b}
        rows.append(row)
    return rows


def real_recording(path: str, hot_learn_ms: int, window: int, centroid: int,
                   ball_radius16: int) -> dict:
    """Each preset on a real sensor's recording: LDSI's reduction beside BAF's (2 and 10 ms, the
    same events), and whether the tracker still follows the object: its track on LDSI's output
    against its track on the raw events (agreement, and the share of time with a position)."""
    from appliances.cn_camera.offline import track_recording
    from appliances.common.recordings import read_events
    from appliances.cn_camera.tracker import TrackerParams

    ev, reader = read_events(path)
    w, h = reader.width or 128, reader.height or 128
    store = to_dv_store(ev)
    tp = TrackerParams().replace(mode=1, window=window, centroid=centroid,
                                 ball_radius16=ball_radius16)
    rows = {"recording": path, "sensor": [w, h], "events": int(len(ev)),
            "duration_s": float((ev["t"][-1] - ev["t"][0]) / 1e6) if len(ev) else 0.0,
            "baf_kept": {f"{ms} ms": baf(store, w, h, ms * 1000).size() / len(ev)
                         for ms in (2, 10)},
            "presets": {}}
    own, _ = presets_for(reader.sensor)
    sets = {"plant": PRESETS, **({own: SENSOR_PRESETS[own]} if own != "plant" else {})}
    runs = [(f"{set_name} {name}", params) for set_name, table in sets.items()
            for name, params in table.items()]
    for label, params in runs:
        rep, _, _ = track_recording(path, params, tp, hot_learn_ms=hot_learn_ms)
        rows["presets"][label] = {
            "kept": 1.0 - rep.reduction, "positions": rep.positions,
            "positions_raw": rep.positions_raw, "coverage": rep.coverage,
            "coverage_raw": rep.coverage_raw, "agreement_px": rep.agreement_px,
            "hot_pixels": rep.hot_pixels}
    return rows


def _print_real(r: dict) -> None:
    click.echo(f"\n{r['recording']}: {r['events']:,} events, {r['duration_s']:.2f} s, "
               f"{r['sensor'][0]}×{r['sensor'][1]}; BAF kept "
               + ", ".join(f"{k} {v:.3f}" for k, v in r["baf_kept"].items()))
    click.echo(f"  {'preset':16s} {'kept':>6s} {'positions':>9s} {'fresh %':>8s} "
               f"{'raw: positions':>14s} {'fresh %':>8s} {'LDSI to raw track p50/p95 px':>29s}")
    for name, m in r["presets"].items():
        a = m["agreement_px"]
        agree = ("-" if a["p50"] is None else f"{a['p50']:.1f} / {a['p95']:.1f}")
        click.echo(f"  {name:16s} {m['kept']:6.3f} {m['positions']:9d} {100 * m['coverage']:8.0f} "
                   f"{m['positions_raw']:14d} {100 * m['coverage_raw']:8.0f} {agree:>29s}")


def _print_text(result: dict) -> None:
    tp = result["throughput"]
    click.echo(f"throughput: {tp['events']:,} plant-like events ({tp['scene_s']} s scene, "
               "1 Hz/px noise), median of runs, M events/s")
    click.echo(f"  {'filter':28s} {'wall':>7s} {'cpu':>7s} {'min':>7s} {'max':>7s} {'out':>10s}")
    for r in tp["rates"]:
        click.echo(f"  {r['name']:28s} {r['wall_meps']:7.1f} {r['cpu_meps']:7.1f} "
                   f"{r['wall_min_meps']:7.1f} {r['wall_max_meps']:7.1f} {r['events_out']:10,}")
    click.echo("  LDSI / BAF(2 ms) events/s, cpu, median of the per-round ratios: " + ", ".join(
        f"{k} {v:.2f}" for k, v in tp["ldsi_over_baf_cpu"].items()))
    click.echo(f"  1 ms batches: {tp['batches_1ms']:,} calls, {tp['us_per_1ms_call_cpu']:.2f} µs "
               "cpu per call")
    click.echo(f"  (dv EventStore built from numpy at {tp['dv_store_build_meps']:.1f} M ev/s, "
               "not timed)")
    for row in result.get("quality", []):
        u = row["unfiltered_track"]
        click.echo(f"\nquality at {row['noise_hz']} Hz/px noise ({row['events']:,} events); "
                   f"tracker unfiltered {u.get('mean_px', float('nan')):.2f} ± "
                   f"{u.get('std_px', float('nan')):.2f} px")
        click.echo(f"  {'preset':7s} {'filter':5s} {'kept':>6s} {'signal':>7s} {'noise':>7s} "
                   f"{'prec':>6s} {'track px':>14s} {'BAF window':>11s}")
        for name, pair in row["presets"].items():
            for label in ("ldsi", "baf"):
                m = pair[label]
                tr = m["track"]
                track = (f"{tr['mean_px']:.2f} ± {tr['std_px']:.2f}" if tr["positions"]
                         else "no positions")
                win = f"{m['window_us'] / 1000:.2f} ms" if label == "baf" else ""
                click.echo(f"  {name:7s} {label:5s} {m['kept']:6.3f} {m['signal_kept']:7.3f} "
                           f"{m['noise_kept']:7.4f} {m['precision']:6.3f} {track:>14s} {win:>11s}")


def _levels(text: str) -> list[float]:
    try:
        levels = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise click.BadParameter(f"{text!r}: comma-separated numbers expected",
                                 param_hint="--noise") from None
    if not levels or any(v < 0 for v in levels):
        raise click.BadParameter(f"{text!r}: non-negative noise levels expected",
                                 param_hint="--noise")
    return levels


@click.command("ldsi")
@click.option("--events", default=3_000_000, show_default=True, type=click.IntRange(10_000),
              help="Plant-like events for the throughput runs.")
@click.option("--repeat", default=5, show_default=True, type=click.IntRange(1, 100))
@click.option("--noise", "noise_levels", default="0.1,1,3,10", show_default=True,
              help="Noise levels (Hz per pixel) for the quality runs, comma separated.")
@click.option("--scene-s", default=10.0, show_default=True, type=click.FloatRange(0.5, 600),
              help="Length of each quality scene.")
@click.option("--quality/--no-quality", "with_quality", default=True, show_default=True)
@click.option("--seed", default=1, show_default=True)
@click.option("--recording", "recordings", multiple=True, type=click.Path(exists=True,
              dir_okay=False), help="A real sensor's recording: each preset's reduction beside "
              "BAF's and the tracker on LDSI vs on the raw events (repeatable; skips the "
              "synthetic runs).")
@click.option("--hot-learn-ms", default=2000, show_default=True, type=click.IntRange(0, 60_000),
              help="--recording: the hot-pixel mask's learning time.")
@click.option("--track-window", default=20, show_default=True, type=click.IntRange(2, 255),
              help="--recording: tracker window (a large object needs more events).")
@click.option("--track-centroid", default=16, show_default=True, type=click.IntRange(0, 63),
              help="--recording: px round the winner that count.")
@click.option("--track-ball16", default=0, show_default=True, type=click.IntRange(0, 255),
              help="--recording: circle radius in 1/16 px (0: weighted mean).")
@click.option("--json", "as_json", is_flag=True)
def command(events: int, repeat: int, noise_levels: str, scene_s: float, with_quality: bool,
            seed: int, recordings: tuple[str, ...], hot_learn_ms: int, track_window: int,
            track_centroid: int, track_ball16: int, as_json: bool) -> None:
    """LDSI throughput per preset vs dv-processing's BAF, and filtering/tracking quality."""
    if recordings:
        from appliances.common.recordings import RecordingError

        try:
            real = [real_recording(r, hot_learn_ms, track_window, track_centroid, track_ball16)
                    for r in recordings]
        except RecordingError as exc:
            raise click.ClickException(str(exc)) from None
        if as_json:
            click.echo(json.dumps({"recordings": real}, indent=2))
        else:
            for r in real:
                _print_real(r)
        return
    levels = _levels(noise_levels)
    result = {"machine_note": "2 shared cores; figures are noisy",
              "throughput": throughput(events, repeat, seed)}
    if with_quality:
        result["quality"] = quality(levels, scene_s, seed)
    if as_json:
        click.echo(json.dumps(result, indent=2))
    else:
        _print_text(result)
