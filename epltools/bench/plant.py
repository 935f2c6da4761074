"""`eplcell bench plant`: can the plant keep real time with room to spare?

Two scenarios: nominal (the `loop` path at medium speed) and high (the `line_x` path at high
speed, the highest event rate of the three paths). For each, two measurements:
- offline: Plant.run free-running (no zenoh): real-time factor (plant s per wall s) and CPU per
  plant second;
- process: the real-time loop at speed factor 1 publishing everything on zenoh (a sequencer
  stands in for cn_io): CPU share of one core (all threads, zenoh's included), late ticks, lag.
Figures are medians over --runs; the machine is shared, so read tails too.
"""
from __future__ import annotations

import json
import statistics
import time

import click

from appliances.cn_io.paths import ValveSequencer

SCENARIOS = {"nominal": ("loop", "medium"), "high": ("line_x", "high")}


def _offline(path: str, speed: str, seconds: float, seed: int) -> dict:
    from appliances.plant.core import Plant

    plant = Plant(seed=seed)
    seq = ValveSequencer(path, speed)
    for _ in plant.run(1.0, seq.step):  # get the ball moving first
        pass
    n = 0
    c0, w0 = time.process_time(), time.perf_counter()
    for tick in plant.run(seconds, seq.step):
        n += len(tick.events)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    return {"rtf": seconds / wall, "cpu_per_plant_s": cpu / seconds, "event_rate_hz": n / seconds}


def _process(path: str, speed: str, seconds: float, seed: int, endpoint: str) -> dict:
    from appliances.common import bus
    from appliances.plant.core import Plant
    from appliances.plant.process import PlantProcess
    from epl.clock import now_ns

    session = bus.open_session(listen=[endpoint])
    try:
        proc = PlantProcess(Plant(seed=seed, t0_ns=now_ns()), session)
        seq = ValveSequencer(path, speed)
        c0, w0 = time.process_time(), time.perf_counter()
        st = proc.run(seconds, 1.0, seq.step)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        proc.close()
    finally:
        session.close()
    return {"cpu_share": cpu / wall, "wall_per_plant_s": wall / seconds,
            "late_ticks": st.late_ticks, "max_lag_ms": st.max_lag_ms,
            "event_rate_hz": st.events / seconds}


def _median(runs: list[dict]) -> dict:
    out = {}
    for k in runs[0]:
        vals = [r[k] for r in runs]
        out[k] = {"median": statistics.median(vals), "min": min(vals), "max": max(vals)}
    return out


@click.command()
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
@click.option("--duration", type=click.FloatRange(min=0.5), default=10.0, show_default=True,
              help="plant seconds per run")
@click.option("--runs", type=click.IntRange(min=1), default=3, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--listen", default="tcp/127.0.0.1:17447", show_default=True,
              help="endpoint the benchmarked process listens on (not 7447: a cell may run)")
def command(as_json: bool, duration: float, runs: int, seed: int, listen: str) -> None:
    """Real-time factor and CPU share of the plant at the nominal and the high-speed path."""
    from appliances.plant.core import warm_up

    warm_up()
    result = {"duration_s": duration, "runs": runs, "target_cpu_share_nominal": 0.25}
    for name, (path, speed) in SCENARIOS.items():
        result[name] = {
            "path": path, "speed": speed,
            "offline": _median([_offline(path, speed, duration, seed) for _ in range(runs)]),
            "process": _median([_process(path, speed, duration, seed, listen) for _ in range(runs)]),
        }
    if as_json:
        click.echo(json.dumps(result, indent=2))
        return
    for name in SCENARIOS:
        r = result[name]
        off, pr = r["offline"], r["process"]
        click.echo(f"{name:8s} {r['path']}/{r['speed']}: {off['event_rate_hz']['median']:.0f} ev/s, "
                   f"offline RTF {off['rtf']['median']:.1f}x, process CPU "
                   f"{100 * pr['cpu_share']['median']:.1f} % of a core "
                   f"(max {100 * pr['cpu_share']['max']:.1f} %), late ticks "
                   f"{pr['late_ticks']['median']:.0f}, max lag {pr['max_lag_ms']['max']:.1f} ms")
