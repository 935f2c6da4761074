"""`eplcell bench live`: does watching a segment disturb it? The MN's own figures in windows
alternating without and with `eplcell latency --live` attached to the running segment.

One raw segment (MN and three CNs in namespaces); per window of S seconds, from the MN's status
file: cycles, skipped cycles (0x1C02), PRes missed and CN drops, PReq→PRes p50/p99 per CN (the
MN's ring). Neighbouring windows compare under the same host load; the summary gives the
median of each figure without and with the watcher.
"""
from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import click


def _figures(status: dict) -> dict:
    c, cns = status["counters"], status["cns"]
    return {"cycles": c["cycles"], "skipped": c["cycles_skipped"],
            "missed": sum(v["pres_missed"] for v in cns.values()),
            "lost": sum(v["lost"] for v in cns.values()),
            "pres_p99_us": {n: v["pres_latency_us"]["p99"] for n, v in cns.items()}}


def _window(cell, seconds: float, watched: bool) -> dict:
    watcher = None
    if watched:
        watcher = subprocess.Popen([sys.executable, "-m", "eplcell", "latency", "--live",
                                    "--run-dir", str(cell.run_dir), "--json"],
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(1.0)  # its start-up (imports) is not what is measured
    a = _figures(cell.statuses()["mn_panel"])
    time.sleep(seconds)
    b = _figures(cell.statuses()["mn_panel"])
    if watcher is not None:
        watcher.terminate()
        watcher.wait(10)
    cycles = b["cycles"] - a["cycles"]
    skipped = b["skipped"] - a["skipped"]
    return {"watched": watched, "seconds": seconds, "cycles": cycles,
            "skipped_pct": round(100 * skipped / max(1, cycles + skipped), 3),
            "pres_missed": b["missed"] - a["missed"], "cn_lost": b["lost"] - a["lost"],
            "pres_p99_us": b["pres_p99_us"]}


@click.command("live")
@click.option("--cycle-us", type=click.IntRange(200, 100_000), default=1000, show_default=True)
@click.option("--window", "window_s", type=click.FloatRange(min=2), default=10.0,
              show_default=True, help="seconds per window")
@click.option("--pairs", type=click.IntRange(1, 100), default=3, show_default=True)
@click.option("--rt", is_flag=True, help="the nodes with --rt")
@click.option("--json", "as_json", is_flag=True)
def command(cycle_us: int, window_s: float, pairs: int, rt: bool, as_json: bool) -> None:
    """The segment's figures without and with `eplcell latency --live` watching it."""
    from eplcell.cell import Cell, can_use_netns
    from eplcell.topology import POWERLINK

    why = can_use_netns()
    if why:
        raise click.ClickException(f"the live-watch benchmark runs in namespaces: {why}")
    run = Path(tempfile.mkdtemp(prefix="eplcell-bench-live-"))
    rows = []
    with Cell(str(run), "raw", cycle_us, rt=rt, appliances=POWERLINK) as cell:
        end = time.monotonic() + 60
        while time.monotonic() < end and not all(
                (s or {}).get("state") == "OPERATIONAL" for s in cell.statuses().values()):
            time.sleep(0.2)
        time.sleep(2)
        for i in range(2 * pairs):
            rows.append(_window(cell, window_s, watched=bool(i % 2)))
            if not as_json:
                click.echo(json.dumps(rows[-1]), err=True)
    summary = {}
    for watched in (False, True):
        sel = [r for r in rows if r["watched"] is watched]
        summary["with" if watched else "without"] = {
            "skipped_pct": statistics.median(r["skipped_pct"] for r in sel),
            "pres_missed": statistics.median(r["pres_missed"] for r in sel),
            "cn_lost": statistics.median(r["cn_lost"] for r in sel),
            "pres_p99_us": {n: statistics.median(r["pres_p99_us"][n] for r in sel)
                            for n in sel[0]["pres_p99_us"]}}
    out = {"cycle_us": cycle_us, "rt": rt, "window_s": window_s, "windows": rows,
           "median": summary}
    click.echo(json.dumps(out, indent=None if as_json else 1))
