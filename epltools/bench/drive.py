"""`eplcell bench drive`: per-cycle cost of the motion and safety logic the CN/MN stages call.

Measures one call of each step function the way a POWERLINK cycle makes it: the 2-axis drive
(moving both axes to and fro in profile position mode), the MN's inverse kinematics, the safety
relay and the I/O image packing. Each call is timed on its own (perf_counter_ns; its own overhead
of ~0.1 µs is included), so medians and tails come out, not just a mean.
"""
from __future__ import annotations

import json
import statistics
import time
from collections.abc import Callable

import click

from appliances.cn_drive.drive import AxisCommand, Drive, DriveInputs
from epltools.bench import gc_paused


def _time_calls(fn: Callable[[int], object], n: int) -> list[float]:
    """Per-call durations in µs of fn(i) for i in range(n), GC paused as a cycle task would."""
    clock = time.perf_counter_ns
    out = [0.0] * n
    with gc_paused():
        for i in range(n):
            t0 = clock()
            fn(i)
            out[i] = (clock() - t0) / 1000.0
    return out


def _summary(samples: list[float]) -> dict[str, float]:
    s = sorted(samples)
    return {"p50_us": statistics.median(s), "p99_us": s[int(0.99 * (len(s) - 1))],
            "max_us": s[-1], "mean_us": statistics.fmean(s)}


def drive_case(n: int) -> list[float]:
    drive = Drive()
    for cw in (0x06, 0x07, 0x0F):
        drive.step(0.001, DriveInputs(True, (AxisCommand(cw, 1, 0.0), AxisCommand(cw, 1, 0.0))))
    # to and fro every 400 cycles, so the profile accelerates, cruises and brakes
    far = DriveInputs(True, (AxisCommand(0x0F, 1, 1.5), AxisCommand(0x0F, 1, -1.0)))
    home = DriveInputs(True, (AxisCommand(0x0F, 1, 0.0), AxisCommand(0x0F, 1, 0.0)))
    step = drive.step
    return _time_calls(lambda i: step(0.001, far if (i // 400) & 1 else home), n)


def kinematics_case(n: int) -> list[float]:
    from appliances.mn_panel import kinematics

    inv = kinematics.inverse
    return _time_calls(lambda i: inv(20.0 + (i % 360), 10.0 + (i % 280)), n)


def safety_case(n: int) -> list[float]:
    from appliances.cn_io.io_image import pack_inputs
    from appliances.cn_io.safety import SafetyRelay

    relay = SafetyRelay()
    step = relay.step
    return _time_calls(lambda i: (step(0.001, pack_inputs(
        estop_cabinet=(i % 1000) < 500, estop_robot=False, reset=(i % 1000) == 700))), n)


CASES = {"drive.step (2 axes)": drive_case, "kinematics.inverse": kinematics_case,
         "safety relay + input image": safety_case}


@click.command()
@click.option("--cycles", default=20000, show_default=True, type=click.IntRange(100, 10_000_000),
              help="calls per repetition")
@click.option("--repeat", default=5, show_default=True, type=click.IntRange(1, 100),
              help="repetitions; the figures are medians over them")
@click.option("--json", "as_json", is_flag=True, help="print JSON instead of text")
def command(cycles: int, repeat: int, as_json: bool) -> None:
    """Per-call cost (µs) of the drive, kinematics and safety step functions."""
    result: dict[str, dict[str, float]] = {}
    for name, case in CASES.items():
        runs = [_summary(case(cycles)) for _ in range(repeat)]
        result[name] = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    if as_json:
        click.echo(json.dumps({"cycles": cycles, "repeat": repeat, "results": result}, indent=2))
        return
    click.echo(f"{cycles} calls x {repeat} runs (medians over runs; machine may be shared)")
    for name, r in result.items():
        click.echo(f"  {name:30s} p50 {r['p50_us']:6.2f} µs  p99 {r['p99_us']:6.2f} µs  "
                   f"max {r['max_us']:7.1f} µs  mean {r['mean_us']:6.2f} µs")
