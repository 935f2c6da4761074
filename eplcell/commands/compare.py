"""`eplcell compare`: the paper's comparison, event path against frame path, as numbers.

Each (speed, source) pair is one real `eplcell up` run, a process of its own with the same seed
and path, writing its `--report`; this command only sequences them and puts the reports side by
side. So every figure here is one a user can reproduce with the `eplcell up` line it prints.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import click

SPEEDS = ("low", "medium", "high")
TRACKERS = ("fresh", "paper")
MOTIONS = ("cyclic", "profile")  # the first is the default, its rows unmarked


def _num(v: object, fmt: str = "{:.1f}") -> str:
    return fmt.format(v) if isinstance(v, (int, float)) else "-"


def row(report: dict) -> dict:
    """The figures of one run that the comparison shows."""
    err, lat = report.get("tracking_error_mm", {}), report.get("latency_ms", {})
    by = report.get("tracking_error_by_motion_mm", {})
    rates = report.get("data_rate_bytes_per_s", {})
    src = report.get("source")
    net = rates.get("event_path_powerlink" if src == "event" else "frame_path_modbus")
    algo = (report.get("algorithm_cost") or {}).get(src) or {}
    return {"rms_mm": err.get("rms"), "p95_mm": err.get("p95"), "max_mm": err.get("max"),
            "moving_p50_mm": by.get("moving", {}).get("p50"),
            "moving_p95_mm": by.get("moving", {}).get("p95"),
            "still_p50_mm": by.get("still", {}).get("p50"),
            "lat_p50_ms": lat.get("p50"), "lat_p99_ms": lat.get("p99"),
            "lat_max_ms": lat.get("max"),
            "sensor_bytes_per_s": rates.get("raw_events" if src == "event" else "frames"),
            "path_bytes_per_s": net,
            "algo_cpu_us_per_s": algo.get("cpu_us_per_s"),
            "algo_us_per_position": algo.get("cpu_us_per_position"),
            "algo_process_percent": algo.get("process_percent"),
            "latency_breakdown_ms": report.get("latency_breakdown_ms") or {},
            "cpu_total": sum((report.get("cpu_percent") or {}).values()) or None,
            "nodes": report.get("nodes")}


def _pair_lines(ev: dict | None, fr: dict | None, motion: str) -> list[str]:
    """The frame/event ratios of one motion mode's pair of rows, and the event latency parts."""
    lines = []
    tag = f"({motion}) " if motion else ""
    if ev and fr and ev["lat_p50_ms"] and fr["lat_p50_ms"] and ev["rms_mm"] and fr["rms_mm"]:
        algo = ""
        if ev.get("algo_cpu_us_per_s") and fr.get("algo_cpu_us_per_s"):
            per_pos = (fr.get("algo_us_per_position") or 0) / (
                ev.get("algo_us_per_position") or 1)
            algo = (f"; algorithm CPU x{fr['algo_cpu_us_per_s'] / ev['algo_cpu_us_per_s']:.1f}"
                    f" per second, x{per_pos:.0f} per position")
        lines.append(f"{'':7s} {tag}frame/event: latency p50 x{fr['lat_p50_ms'] / ev['lat_p50_ms']:.1f}"
                     f", p99 x{(fr['lat_p99_ms'] or 0) / (ev['lat_p99_ms'] or 1):.1f}; "
                     f"RMS error x{fr['rms_mm'] / ev['rms_mm']:.1f}{algo}")
    parts = (ev or {}).get("latency_breakdown_ms") or {}
    if parts:
        lines.append(f"{'':7s} {tag}event latency parts p50/p99 ms: " + ", ".join(
            f"{k} {_num(v.get('p50'), '{:.2f}')}/{_num(v.get('p99'), '{:.2f}')}"
            for k, v in parts.items()))
    return lines


def table(results: dict[str, dict[str, dict]]) -> str:
    w = max([11, *(len(src) for by_src in results.values() for src in by_src)])
    head = (f"{'speed':7s} {'source':{w}s} {'RMS mm':>7s} {'moving p50':>10s} {'p95':>6s} "
            f"{'still p50':>9s} {'lat p50':>8s} {'lat p99':>8s} {'lat max':>8s} "
            f"{'sensor kB/s':>11s} {'to panel kB/s':>13s} {'algo CPU-µs/s':>13s} "
            f"{'µs/position':>11s} {'CPU %':>6s}")
    lines = [head, "-" * len(head)]
    for speed, by_src in results.items():
        for src, r in by_src.items():
            lines.append(
                f"{speed:7s} {src:{w}s} {_num(r['rms_mm']):>7s} {_num(r.get('moving_p50_mm')):>10s} "
                f"{_num(r.get('moving_p95_mm')):>6s} {_num(r.get('still_p50_mm')):>9s} "
                f"{_num(r['lat_p50_ms'], '{:.2f}'):>8s} {_num(r['lat_p99_ms'], '{:.2f}'):>8s} "
                f"{_num(r['lat_max_ms'], '{:.2f}'):>8s} "
                f"{_num((r['sensor_bytes_per_s'] or 0) / 1000):>11s} "
                f"{_num((r['path_bytes_per_s'] or 0) / 1000):>13s} "
                f"{_num(r.get('algo_cpu_us_per_s'), '{:.0f}'):>13s} "
                f"{_num(r.get('algo_us_per_position'), '{:.1f}'):>11s} "
                f"{_num(r['cpu_total'], '{:.0f}'):>6s}")
        for m in ("", *(f"-{mo}" for mo in MOTIONS[1:])):
            lines += _pair_lines(by_src.get(f"event{m}"), by_src.get(f"frame{m}"), m[1:])
    return "\n".join(lines)


def picture(path: Path, results: dict[str, dict[str, dict]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 3.8))
    speeds = list(results)
    labels = list(dict.fromkeys(k for by in results.values() for k in by))
    width = 0.8 / max(len(labels), 1)
    for i, (key, label) in enumerate((("moving_p50_mm", "tracking error, ball moving, p50 (mm)"),
                                      ("lat_p50_ms", "latency p50 (ms), bars: p99"),
                                      ("algo_cpu_us_per_s", "algorithm CPU (µs per s)"))):
        ax = axes[i]
        for j, src in enumerate(labels):
            vals = [results[s].get(src, {}).get(key) or 0 for s in speeds]
            xs = [k + (j - (len(labels) - 1) / 2) * width for k in range(len(speeds))]
            if key == "lat_p50_ms":
                p99 = [results[s].get(src, {}).get("lat_p99_ms") or 0 for s in speeds]
                ax.bar(xs, vals, width * 0.95, label=src,
                       yerr=[[0] * len(vals), [max(0, b - a) for a, b in zip(vals, p99)]])
            else:
                ax.bar(xs, vals, width * 0.95, label=src)
        ax.set_xticks(range(len(speeds)), speeds)
        ax.set_title(label)
        ax.legend()
        if not any(results[sp].get(src, {}).get(key) for sp in speeds for src in labels):
            ax.text(0.5, 0.5, "no figures in the reports", ha="center", va="center",
                    transform=ax.transAxes, color="0.4")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


@dataclass(frozen=True)
class Run:
    """One `eplcell up` of the comparison: its row label and what it passes to `up`."""

    speed: str
    label: str  # event, frame; -paper for the paper's tracker, -profile for profile position
    source: str
    tracker: str | None  # None: the frame source (the camera's tracker does not count)
    motion: str


def plan(speeds: tuple[str, ...], trackers: tuple[str, ...], motions: tuple[str, ...]) -> list[Run]:
    """The runs, speed by speed: for each motion mode, the event source with each tracker, then
    the frame source. The defaults (fresh tracker, cyclic synchronous position) carry no
    suffix, so a plain comparison reads event / frame."""
    runs = []
    for speed in speeds:
        for motion in motions:
            m = "" if motion == "cyclic" else f"-{motion}"
            for tracker in trackers:
                t = "" if tracker == "fresh" else f"-{tracker}"
                runs.append(Run(speed, f"event{t}{m}", "event", tracker, motion))
            runs.append(Run(speed, f"frame{m}", "frame", None, motion))
    return runs


def _choices(value: str, known: tuple[str, ...], hint: str) -> tuple[str, ...]:
    """A comma list of known names, in the order given (a one-line error otherwise)."""
    chosen = tuple(dict.fromkeys(v.strip() for v in value.split(",") if v.strip()))
    bad = [v for v in chosen if v not in known]
    if bad or not chosen:
        raise click.BadParameter(f"unknown {', '.join(bad) or repr(value)}; a comma list of "
                                 + ", ".join(known), param_hint=hint)
    return chosen


@click.command()
@click.option("--speeds", default=",".join(SPEEDS), show_default=True,
              help="comma list of low, medium, high")
@click.option("--path", "path_", type=click.IntRange(1, 3), default=1, show_default=True)
@click.option("--seed", type=int, default=1, show_default=True)
@click.option("--duration", type=click.FloatRange(min=10.0), default=30.0, show_default=True,
              help="seconds per run (the first 5 are not scored)")
@click.option("--cycle-us", type=click.IntRange(200, 100_000), default=None,
              help="passed to each eplcell up (default: its own)")
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), default=None,
              help="folder for the runs, compare.json and compare.png")
@click.option("--trackers", default="fresh", show_default=True,
              help="the camera's tracker(s) for the event runs, comma list of fresh, paper "
                   "(each is a row: event = fresh, event-paper = the paper's windows)")
@click.option("--motions", default="cyclic", show_default=True,
              help="how the drive follows, comma list of cyclic, profile (each a pair of "
                   "rows: event / frame = cyclic, event-profile / frame-profile)")
def command(speeds: str, path_: int, seed: int, duration: float, cycle_us: int | None,
            out_dir: str | None, trackers: str, motions: str) -> None:
    """Run the cell with the event and the frame source at each speed; print them side by side."""
    runs = plan(_choices(speeds, SPEEDS, "--speeds"), _choices(trackers, TRACKERS, "--trackers"),
                _choices(motions, MOTIONS, "--motions"))
    out = Path(out_dir or Path("/tmp/eplcell", time.strftime("compare-%Y%m%d-%H%M%S")))
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, dict]] = {}
    for r in runs:
        run = out / f"{r.speed}-{r.label}"
        report = run / "report.json"
        cmd = [sys.executable, "-m", "eplcell", "up", "--quiet", "--duration",
               str(duration), "--source", r.source, "--speed", r.speed, "--path", str(path_),
               "--seed", str(seed), "--run-dir", str(run), "--report", str(report),
               "--motion", r.motion]
        if r.tracker:
            cmd += ["--tracker", r.tracker]
        if cycle_us:
            cmd += ["--cycle-us", str(cycle_us)]
        click.echo("eplcell compare: " + " ".join(["eplcell", *cmd[3:]]), err=True)
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True, timeout=duration + 180)
        (out / f"{r.speed}-{r.label}.log").write_text(proc.stdout)
        if proc.returncode != 0 or not report.exists():
            tail = "\n".join(proc.stdout.splitlines()[-8:])
            raise click.ClickException(f"the {r.speed}/{r.label} run failed "
                                       f"(exit {proc.returncode}):\n{tail}")
        results.setdefault(r.speed, {})[r.label] = row(json.loads(report.read_text()))
    (out / "compare.json").write_text(json.dumps(
        {"path": path_, "seed": seed, "duration_s": duration, "results": results}, indent=2))
    picture(out / "compare.png", results)
    click.echo(table(results))
    click.echo(f"compare: {out / 'compare.json'} (+ compare.png)")
