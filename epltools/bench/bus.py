"""`eplcell bench bus`: what one zenoh sample costs the process that receives it.

The camera node's input in the cell: the plant's event batches (Key.EVENTS, 40 events, 1 kHz)
reach a callback on zenoh's receiving thread, which decodes the batch, queues it and wakes the
node's thread through an eventfd; the node's thread drains the queue. Here a publisher process
sends such batches at --rate and a subscriber process does exactly that, and reports its own
CPU time (getrusage: every thread, zenoh's included) per sample over the middle of the run.

Variants, run interleaved in each round, in fresh processes:
- ``kept``: the cell's subscription (``bus.subscribe``: the zenoh thread's Python thread state
  is kept after the first sample, see ``bus._keep_thread_state``);
- ``per-sample``: zenoh-python's own callback, whose thread state is made and freed per sample;
each with and without mlockall (the appliances lock their memory when they run real-time),
and under each of zenoh's runtime layouts asked for (``--runtimes``): ``cell``, the one every
appliance runs (``bus.ZENOH_RUNTIME``: all of zenoh on its tx thread), and ``zenoh``, zenoh's
own default (several threads that wake each other per sample). Publisher and subscriber run
the same layout.
"""
from __future__ import annotations

import json
import os
import resource
import select
import statistics
import subprocess
import sys
import time
from collections import deque
from pathlib import Path

import click
import numpy as np

from appliances.common import bus
from appliances.common.events import EVENT_DTYPE
from epl.runtime.realtime import lock_memory

ROOT = Path(__file__).resolve().parents[2]
VARIANTS = ("kept", "per-sample")
#: --runtimes: ZENOH_RUNTIME of both processes; "()" is zenoh's default
RUNTIMES = {"cell": bus.ZENOH_RUNTIME, "zenoh": "()"}


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def publish(endpoint: str, rate: int, seconds: float, events: int) -> None:
    """Event batches of `events` records at `rate` per second, for `seconds`."""
    session = bus.plant_session(listen=[endpoint])
    pub = bus.BusPublisher(session, bus.Key.EVENTS)
    batch = np.zeros(events, EVENT_DTYPE)
    batch["x"], batch["y"] = np.arange(events) % 128, np.arange(events) // 128
    period = 1.0 / rate
    t_next = time.monotonic()
    t_end = t_next + seconds
    while t_next < t_end:
        batch["t"] = time.time_ns() // 1000
        pub.put({"events": batch})
        t_next += period
        delay = t_next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    pub.close()
    session.close()


def subscribe(endpoint: str, seconds: float, variant: str, mlock: bool) -> dict:
    """Receive as the camera node does for `seconds`; CPU per sample over [1 s, seconds − 1 s)."""
    locked = lock_memory() is None if mlock else False
    session = bus.client_session(connect=[endpoint])
    inbox: deque = deque()
    wake = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC)
    schema = bus.SCHEMAS[bus.Key.EVENTS]

    def on_sample(sample: object) -> None:
        try:
            msg = bus.decode(schema, sample.payload.to_bytes())
        except bus.PayloadError:
            return
        inbox.append(msg["events"])
        os.eventfd_write(wake, 1)

    if variant == "kept":
        sub = bus.subscribe(session, bus.Key.EVENTS, on_sample)
    else:
        import zenoh

        sub = session.declare_subscriber(bus.Key.EVENTS,
                                         zenoh.handlers.Callback(on_sample, indirect=False))
    got = 0
    marks: list[tuple[float, float, int]] = []
    t0 = time.monotonic()
    checkpoints = [t0 + 1.0, t0 + seconds - 1.0]
    while time.monotonic() < t0 + seconds:
        select.select([wake], [], [], 0.05)
        try:
            os.eventfd_read(wake)
        except BlockingIOError:
            pass
        while inbox:
            inbox.popleft()
            got += 1
        if checkpoints and time.monotonic() >= checkpoints[0]:
            checkpoints.pop(0)
            marks.append((time.monotonic(), _cpu_s(), got))
    sub.undeclare()
    session.close()
    if len(marks) < 2 or marks[1][2] == marks[0][2]:
        return {"variant": variant, "mlock": locked, "samples": 0}
    (w0, c0, n0), (w1, c1, n1) = marks[:2]
    return {"variant": variant, "mlock": locked, "samples": n1 - n0,
            "cpu_percent": round(100 * (c1 - c0) / (w1 - w0), 1),
            "cpu_us_per_sample": round((c1 - c0) / (n1 - n0) * 1e6, 1)}


def one_run(variant: str, mlock: bool, runtime: str, rate: int, seconds: float, events: int,
            port: int) -> dict:
    endpoint = f"tcp/127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "epltools.bench.bus"]
    env = {**os.environ, "ZENOH_RUNTIME": RUNTIMES[runtime]}
    pub = subprocess.Popen([*cmd, "publish", endpoint, str(rate), str(seconds + 2), str(events)],
                           cwd=ROOT, env=env)
    try:
        out = subprocess.run([*cmd, "subscribe", endpoint, str(seconds), variant,
                              "1" if mlock else "0"], cwd=ROOT, capture_output=True, text=True,
                             timeout=seconds + 30, env=env)
    finally:
        try:
            pub.wait(timeout=seconds + 30)
        except subprocess.TimeoutExpired:
            pub.kill()
            pub.wait()
    if out.returncode != 0:
        raise click.ClickException(f"subscriber failed: {out.stderr.strip().splitlines()[-1:]}")
    return {**json.loads(out.stdout.strip().splitlines()[-1]), "runtime": runtime}


def _runtimes(_ctx: click.Context, _param: click.Parameter, value: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in value.split(",") if n.strip())
    bad = [n for n in names if n not in RUNTIMES]
    if bad or not names:
        raise click.BadParameter(f"{', '.join(bad) or value!r}: choose from {', '.join(RUNTIMES)}")
    return names


@click.command(name="bus")
@click.option("--rate", type=click.IntRange(1, 20000), default=1000, show_default=True,
              help="samples per second (the plant's event batches: 1000)")
@click.option("--events", type=click.IntRange(1, 100000), default=40, show_default=True,
              help="events per batch (the cell's nominal scene: about 40)")
@click.option("--seconds", type=click.FloatRange(3, 600), default=8, show_default=True,
              help="length of each run (the first and last second are not measured)")
@click.option("--runs", type=click.IntRange(1, 50), default=3, show_default=True,
              help="rounds; each runs every variant once, interleaved")
@click.option("--port", type=click.IntRange(1024, 65535), default=17460, show_default=True,
              help="loopback TCP port of the publisher")
@click.option("--runtimes", default="cell,zenoh", show_default=True, callback=_runtimes,
              help="zenoh runtime layouts, comma separated: cell (the appliances'), zenoh "
                   "(zenoh's default)")
@click.option("--json", "as_json", is_flag=True, help="print JSON")
def command(rate: int, events: int, seconds: float, runs: int, port: int,
            runtimes: tuple[str, ...], as_json: bool) -> None:
    """CPU per received zenoh sample: the cell's subscription against zenoh-python's own, the
    cell's zenoh runtimes against zenoh's default."""
    configs = [(rt, mlock, variant) for rt in runtimes for mlock in (True, False)
               for variant in VARIANTS]
    rows: list[dict] = []
    for _ in range(runs):
        for rt, mlock, variant in configs:
            rows.append(one_run(variant, mlock, rt, rate, seconds, events, port))
    summary = {}
    for rt, mlock, variant in configs:
        mine = [r for r in rows if r["variant"] == variant and r["mlock"] == mlock
                and r["runtime"] == rt and r["samples"]]
        if mine:
            summary[f"{rt} {variant}{' mlock' if mlock else ''}"] = {
                "cpu_us_per_sample_median": statistics.median(
                    r["cpu_us_per_sample"] for r in mine),
                "cpu_percent_median": statistics.median(r["cpu_percent"] for r in mine),
                "runs": [r["cpu_us_per_sample"] for r in mine]}
    result = {"rate": rate, "events": events, "seconds": seconds,
              "load_1min": os.getloadavg()[0], "summary": summary, "rows": rows}
    if as_json:
        click.echo(json.dumps(result, indent=1))
        return
    click.echo(f"{rate} samples/s of {events} events, {runs} rounds of {seconds:g} s")
    for name, s in summary.items():
        click.echo(f"  {name:24s} {s['cpu_us_per_sample_median']:7.1f} µs/sample  "
                   f"{s['cpu_percent_median']:5.1f} % of a core  (runs: {s['runs']})")


def _main(argv: list[str]) -> None:
    role = argv[0]
    if role == "publish":
        publish(argv[1], int(argv[2]), float(argv[3]), int(argv[4]))
    elif role == "subscribe":
        print(json.dumps(subscribe(argv[1], float(argv[2]), argv[3], argv[4] == "1")))
    else:
        raise SystemExit("usage: python -m epltools.bench.bus publish|subscribe ...")


if __name__ == "__main__":
    _main(sys.argv[1:])
