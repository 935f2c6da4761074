"""`eplcell bench plant`: can the plant keep real time with room to spare, in a running cell?

Two scenarios: nominal (the `loop` path at medium speed) and high (the `line_x` path at high
speed, the highest event rate of the three paths). For each, three measurements, all as CPU time
per plant second (all threads, zenoh's included), which holds up on a loaded machine better than
any wall-clock figure:
- offline: Plant.run free-running (no zenoh): real-time factor and CPU per plant second;
- alone: the real-time loop at speed factor 1, publishing on zenoh with nobody subscribed (a
  sequencer stands in for cn_io);
- cell: the plant's own process (``python -m appliances.plant``, as the cell starts it) with one
  zenoh peer per appliance that talks to it, each its own process doing what that appliance does
  on the bus: cn_camera subscribes the events, vision_pc the frames, the scorer
  (``eplcell.scorer`` itself) truth, events and frames, cn_drive publishes the arm angles every
  1 ms cycle and subscribes the STO wire, cn_io runs the path's valve sequence and publishes the
  outputs (on change and every 100 ms) and the STO wire (every 10 ms) and subscribes the
  buttons. Target: at most 25 % of one core here (nominal and high).

``--breakdown`` runs the cell scenario with the loop in this process and prints where the main
thread's CPU goes per tick (advance = the compiled tick + frames, inputs, each put, the sleep).
``--soak S`` runs the cell scenario S seconds and fits the plant's RSS slope (MiB/h), with
``--stall-every T`` stopping the plant for a moment every T seconds (SIGSTOP/SIGCONT: a host
stall, after which the loop catches up), which is what made its memory grow.
Figures are medians over --runs; the machine is shared, so read tails too.
"""
from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import click

SCENARIOS = {"nominal": ("loop", "medium"), "high": ("line_x", "high")}
#: the appliances that talk to the plant on zenoh, as peers of the cell scenario (the scorer is
#: eplcell.scorer itself)
PEERS = ("camera", "vision", "drive", "io", "scorer")
WARMUP_S = 5.0  # the cell scenario's peers connect and the plant settles before measuring


# --- the peers -------------------------------------------------------------------------------
def _peer(role: str, endpoint: str, path: str, speed: str) -> None:
    """One appliance's zenoh traffic to and from the plant (see the module docstring)."""
    import math

    from appliances.common import bus
    from appliances.common.bus import Key

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    s = bus.client_session(connect=[endpoint])
    subs: list = []
    if role == "camera":
        subs.append(bus.BusSubscriber(s, Key.EVENTS, lambda m: None))
    elif role == "vision":
        subs.append(bus.BusSubscriber(s, Key.FRAMES, lambda m: None))
    elif role == "drive":
        subs.append(s.declare_subscriber(Key.STO_WIRE, lambda sample: None))
        pub = bus.RecordPublisher(s, Key.ANGLES, "<qdd")
        t0, k = time.monotonic(), 0
        while not stop.is_set():  # a moving arm: the drive publishes every 1 ms cycle
            k += 1
            t = time.monotonic() - t0
            pub.put(time.time_ns(), 2.0 + 0.1 * math.sin(t), 1.0 + 0.1 * math.cos(t))
            time.sleep(max(0.0, t0 + k * 1e-3 - time.monotonic()))
    elif role == "io":
        from appliances.cn_io.paths import ValveSequencer

        subs.append(bus.BusSubscriber(s, Key.BUTTONS, lambda m: None))
        wire = bus.RecordPublisher(s, Key.STO_WIRE, "<qBBB", express=True)
        outs = bus.RecordPublisher(s, Key.OUTPUTS, "<qBB", express=True)
        seq = ValveSequencer(path, speed)
        t0, k, last, t_pub = time.monotonic(), 0, None, 0.0
        while not stop.is_set():
            k += 1
            now = time.monotonic()
            v = seq.step(now - t0)
            if v != last or now - t_pub >= 0.1:
                outs.put(time.time_ns(), v, 1)
                last, t_pub = v, now
            if k % 10 == 0:
                wire.put(time.time_ns(), 1, 2, 7)
            time.sleep(max(0.0, t0 + k * 1e-3 - time.monotonic()))
    else:
        raise SystemExit(f"unknown peer role {role!r}")
    stop.wait()
    s.close()


class _Peers:
    """The cell scenario's peers (and the real scorer), started and stopped together."""

    def __init__(self, endpoint: str, path: str, speed: str, without: tuple[str, ...] = ()) -> None:
        self._dir = tempfile.TemporaryDirectory(prefix="bench-plant-")
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
        env.pop("ZENOH_RUNTIME", None)  # the peers run as the appliances do (bus.ZENOH_RUNTIME)
        self.procs = [subprocess.Popen([sys.executable, "-m", "epltools.bench.plant", role,
                                        endpoint, path, speed], env=env)
                      for role in PEERS if role not in without and role != "scorer"]
        if "scorer" not in without:
            self.procs.append(subprocess.Popen(
                [sys.executable, "-m", "eplcell.scorer", "--connect", endpoint, "--run-dir",
                 self._dir.name], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))

    def close(self) -> None:
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self._dir.cleanup()


# --- CPU of a process, per thread ---------------------------------------------------------------
def _thread_cpu(pid: int | str = "self") -> Counter:
    """CPU seconds so far per thread name (zenoh names its runtimes' threads rx-0, tx-0, ...)."""
    tick = os.sysconf("SC_CLK_TCK")
    out: Counter = Counter()
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            name = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            f = Path(f"/proc/{pid}/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[name] += (int(f[11]) + int(f[12])) / tick
    return out


def _rss_mib(pid: int | str = "self") -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS"):
            return int(line.split()[1]) / 1024
    raise OSError(f"no VmRSS for {pid}")


# --- measurements -----------------------------------------------------------------------------
def _offline(path: str, speed: str, seconds: float, seed: int) -> dict:
    from appliances.cn_io.paths import ValveSequencer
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


def _alone(path: str, speed: str, seconds: float, seed: int, endpoint: str) -> dict:
    from appliances.cn_io.paths import ValveSequencer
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
    return {"cpu_per_plant_s": cpu / seconds, "wall_per_plant_s": wall / seconds,
            "late_ticks": st.late_ticks, "max_lag_ms": st.max_lag_ms,
            "event_rate_hz": st.events / seconds}


class _Plant:
    """The plant's own process (the real command line), its stderr read in the background."""

    def __init__(self, endpoint: str, seed: int, rt: bool) -> None:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
        self.proc = subprocess.Popen(_plant_argv(endpoint, seed, None, rt), env=env,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self.running = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line.rstrip())
            if line.startswith("plant: seed"):  # printed as the loop starts
                self.running.set()
        self.running.set()

    def wait_running(self, timeout: float = 120.0) -> None:
        if not self.running.wait(timeout) or self.proc.poll() is not None:
            raise click.ClickException("the plant did not start: " + " | ".join(self.lines[-5:]))

    def stop(self) -> dict:
        """SIGTERM; the plant's own JSON report (its last stderr line)."""
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        time.sleep(0.2)
        for line in self.lines[::-1]:
            if line.startswith("{"):
                return json.loads(line)
        return {}


def _plant_argv(endpoint: str, seed: int, duration: float | None, rt: bool) -> list[str]:
    argv = [sys.executable, "-m", "appliances.plant", "--listen", endpoint, "--seed", str(seed)]
    if duration is not None:
        argv += ["--duration", str(duration)]
    return argv + (["--rt"] if rt else [])


def _cell(path: str, speed: str, seconds: float, seed: int, endpoint: str, rt: bool,
          without: tuple[str, ...] = ()) -> dict:
    """The plant's own process among the peers: CPU per plant second between two samples
    `seconds` apart, taken once its loop runs and the peers are connected (speed factor 1)."""
    plant = _Plant(endpoint, seed, rt)
    peers = _Peers(endpoint, path, speed, without)
    try:
        plant.wait_running()
        time.sleep(WARMUP_S)
        pid = plant.proc.pid
        c0, w0 = _thread_cpu(pid), time.monotonic()
        time.sleep(seconds)
        c1, wall = _thread_cpu(pid), time.monotonic() - w0
    finally:
        report = plant.stop()
        peers.close()
    threads = {k: (c1[k] - c0.get(k, 0.0)) / wall for k in c1 if c1[k] - c0.get(k, 0.0) > 0}
    run_s = max(report.get("wall_s", 0.0), 1e-9)
    return {"cpu_per_plant_s": sum(threads.values()),
            "zenoh_threads": sum(v for k, v in threads.items() if k != "python3"),
            "threads": dict(sorted(threads.items(), key=lambda kv: -kv[1])),
            "late_ticks_per_s": report.get("late_ticks", 0) / run_s,
            "event_rate_hz": report.get("events", 0) / run_s,
            "angles_received_hz": report.get("angles_received", 0) / run_s}


def _breakdown(path: str, speed: str, seconds: float, seed: int, endpoint: str, rt: bool,
               without: tuple[str, ...] = ()) -> dict:
    """The cell scenario with the loop here, its main thread's CPU per tick by part."""
    from appliances.common import bus
    from appliances.plant import process as process_mod
    from appliances.plant.core import Plant
    from epl.clock import now_ns

    if rt:
        from appliances.plant.__main__ import RT_PRIORITY
        from epl.runtime.realtime import apply_realtime

        click.echo(f"plant: {apply_realtime(RT_PRIORITY)}", err=True)
    acc: Counter = Counter()
    clk = time.thread_time_ns

    def timed(label: str, fn):
        def wrapper(*a, **k):
            t = clk()
            try:
                return fn(*a, **k)
            finally:
                acc[label] += clk() - t
        return wrapper

    session = bus.open_session(listen=[endpoint])
    peers = _Peers(endpoint, path, speed, without)
    saved = process_mod.time
    try:
        proc = process_mod.PlantProcess(Plant(seed=seed, t0_ns=now_ns()), session)
        plant = proc.plant
        plant.advance = timed("advance (tick kernel, assemble)", plant.advance)
        plant._frames = timed("  of which frames", plant._frames)
        proc._apply_inputs = timed("inputs (poll, decode, set)", proc._apply_inputs)
        for pub in (proc.pub_events, proc.pub_labels, proc.pub_frames, proc.pub_truth,
                    proc.pub_buttons):
            label = f"put {pub.key.rsplit('/', 1)[-1]}"
            pub.put_buffer = timed(label, pub.put_buffer)
            pub.put = timed(label, pub.put)

        class _Time:  # the loop's sleep, timed (CPU of the wake-up)
            sleep = staticmethod(timed("sleep (wake-up)", time.sleep))
        process_mod.time = _Time
        time.sleep(WARMUP_S)
        th0, m0 = _thread_cpu(), clk()
        st = proc.run(seconds, 1.0)
        main = clk() - m0
        th1 = _thread_cpu()
        proc.close()
    finally:
        process_mod.time = saved
        peers.close()
        session.close()
    ticks = max(st.ticks, 1)
    order = ["advance (tick kernel, assemble)", "  of which frames", "inputs (poll, decode, set)"]
    parts = {k: acc[k] / 1e3 / ticks for k in order + sorted(set(acc) - set(order))}
    parts["other (loop, stats)"] = main / 1e3 / ticks - sum(
        v for k, v in parts.items() if not k.startswith("  "))
    return {"us_per_tick": parts, "main_thread_us_per_tick": main / 1e3 / ticks,
            "threads_per_plant_s": {k: (th1[k] - th0.get(k, 0.0)) / seconds for k in th1
                                    if th1[k] - th0.get(k, 0.0) > 0}}


def _soak(path: str, speed: str, seconds: float, seed: int, endpoint: str, rt: bool,
          stall_every: float | None, without: tuple[str, ...] = ()) -> dict:
    """RSS of the plant's process among the peers, every 5 s; slope fitted after WARMUP_S."""
    import numpy as np

    plant = _Plant(endpoint, seed, rt)
    peers = _Peers(endpoint, path, speed, without)
    samples, stalls = [], 0
    try:
        plant.wait_running()
        time.sleep(WARMUP_S)
        pid = plant.proc.pid
        t0 = time.monotonic()
        next_stall = t0 + stall_every if stall_every else None
        while time.monotonic() - t0 < seconds and plant.proc.poll() is None:
            samples.append((time.monotonic() - t0, _rss_mib(pid)))
            if next_stall is not None and time.monotonic() >= next_stall:
                os.kill(pid, signal.SIGSTOP)
                time.sleep(1.5)
                os.kill(pid, signal.SIGCONT)
                stalls += 1
                next_stall += stall_every
            time.sleep(5.0)
    finally:
        plant.stop()
        peers.close()
    t = np.array([s[0] for s in samples])
    r = np.array([s[1] for s in samples])
    keep = t >= 10.0
    slope = float(np.polyfit(t[keep], r[keep], 1)[0] * 3600) if keep.sum() > 2 else float("nan")
    return {"seconds": seconds, "stalls": stalls, "rss_start_mib": float(r[keep][0]) if keep.any() else None,
            "rss_end_mib": float(r[-1]) if len(r) else None, "slope_mib_per_h": slope,
            "samples": [(round(a, 1), round(b, 2)) for a, b in samples]}


def _median(runs: list[dict]) -> dict:
    out = {}
    for k in runs[0]:
        vals = [r[k] for r in runs]
        if all(isinstance(v, (int, float)) for v in vals):
            out[k] = {"median": statistics.median(vals), "min": min(vals), "max": max(vals)}
        else:
            out[k] = vals[len(vals) // 2]
    return out


@click.command()
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
@click.option("--duration", type=click.FloatRange(min=0.5), default=10.0, show_default=True,
              help="plant seconds per run")
@click.option("--runs", type=click.IntRange(min=1), default=3, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--listen", default="tcp/127.0.0.1:17447", show_default=True,
              help="endpoint the benchmarked plant listens on (not 7447: a cell may run)")
@click.option("--scenario", type=click.Choice(["all", *SCENARIOS]), default="all",
              show_default=True)
@click.option("--rt", is_flag=True, help="the plant under SCHED_FIFO 70 as in the cell (root)")
@click.option("--breakdown", is_flag=True, help="only the cell scenario's per-tick CPU by part")
@click.option("--soak", type=click.FloatRange(min=30.0), default=None,
              help="only an RSS soak of this many seconds in the cell scenario")
@click.option("--stall-every", type=click.FloatRange(min=5.0), default=None,
              help="with --soak: stop the plant 1.5 s every this many seconds")
@click.option("--without", multiple=True, type=click.Choice(PEERS),
              help="leave this peer out of the cell scenario (repeatable), to see its share")
def command(as_json: bool, duration: float, runs: int, seed: int, listen: str, scenario: str,
            rt: bool, breakdown: bool, soak: float | None, stall_every: float | None,
            without: tuple[str, ...]) -> None:
    """CPU per plant second of the plant, offline, alone and in the cell's zenoh traffic."""
    from appliances.plant.core import warm_up

    warm_up()
    names = list(SCENARIOS) if scenario == "all" else [scenario]
    if soak is not None:
        path, speed = SCENARIOS[names[0]]
        res = _soak(path, speed, soak, seed, listen, rt, stall_every, without)
        if as_json:
            click.echo(json.dumps(res, indent=2))
        else:
            click.echo(f"plant RSS {res['rss_start_mib']:.1f} -> {res['rss_end_mib']:.1f} MiB "
                       f"over {soak:.0f} s ({res['stalls']} stalls): "
                       f"{res['slope_mib_per_h']:+.1f} MiB/h")
        return
    if breakdown:
        path, speed = SCENARIOS[names[0]]
        res = _breakdown(path, speed, duration, seed, listen, rt, without)
        if as_json:
            click.echo(json.dumps(res, indent=2))
            return
        click.echo(f"main thread {res['main_thread_us_per_tick']:.1f} us per tick:")
        for k, v in res["us_per_tick"].items():
            click.echo(f"  {k:34s} {v:7.1f} us")
        click.echo("threads, CPU per plant second: " + ", ".join(
            f"{k} {100 * v:.1f} %" for k, v in sorted(res["threads_per_plant_s"].items(),
                                                     key=lambda kv: -kv[1])))
        return
    result: dict = {"duration_s": duration, "runs": runs, "target_cpu_per_plant_s": 0.25,
                    "peers": [p for p in PEERS if p not in without]}
    for name in names:
        path, speed = SCENARIOS[name]
        result[name] = {
            "path": path, "speed": speed,
            "offline": _median([_offline(path, speed, duration, seed) for _ in range(runs)]),
            "alone": _median([_alone(path, speed, duration, seed, listen) for _ in range(runs)]),
            "cell": _median([_cell(path, speed, duration, seed, listen, rt, without)
                             for _ in range(runs)]),
        }
    if as_json:
        click.echo(json.dumps(result, indent=2))
        return
    for name in names:
        r = result[name]
        off, al, ce = r["offline"], r["alone"], r["cell"]
        click.echo(f"{name:8s} {r['path']}/{r['speed']}: {off['event_rate_hz']['median']:.0f} ev/s; "
                   f"CPU per plant second: offline {100 * off['cpu_per_plant_s']['median']:.1f} %, "
                   f"alone {100 * al['cpu_per_plant_s']['median']:.1f} %, in the cell "
                   f"{100 * ce['cpu_per_plant_s']['median']:.1f} % (max "
                   f"{100 * ce['cpu_per_plant_s']['max']:.1f} %; zenoh's threads "
                   f"{100 * ce['zenoh_threads']['median']:.1f} %); late ticks in the cell "
                   f"{ce['late_ticks_per_s']['median']:.1f}/s")


if __name__ == "__main__":  # a peer of the cell scenario: python -m epltools.bench.plant ROLE EP PATH SPEED
    _peer(*sys.argv[1:5])
