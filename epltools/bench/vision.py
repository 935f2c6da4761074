"""`eplcell bench vision`: the frame-camera path's accuracy, speed and latency.

Three parts, each with its figures in docs/bench_vision.md:
- accuracy: offline plant runs on every cn_io path at the three speeds, light on (lit
  parameters) and off (dark parameters): position error against the ground truth at
  mid-exposure, share of frames with status OK, pipeline time per frame;
- server: the panel's Modbus/TCP server in this process, a 64 Hz client (the vision PC's own
  PanelLink, FC 23 per frame): the server thread's CPU (psutil, per thread), per request, the
  round trip, and how much a 1 ms "cycle" thread in the same process is delayed with and without
  the Modbus traffic (the POWERLINK cycle shares the panel process with the server);
- end to end: plant frames replayed on zenoh at 64 Hz (stamped at publication) into a real
  `python -m appliances.vision_pc` process writing to the server here: latency from the frame
  timestamp to the value being usable in the panel (received_ns - frame_ts_ns), p50/p99.
"""
from __future__ import annotations

import json
import math
import statistics
import subprocess
import sys
import threading
import time

import click
import numpy as np

SPEEDS = ("low", "medium", "high")
PATHS = ("loop", "line_x", "line_y")


def _pct(values, qs=(50, 99)) -> dict[str, float]:
    if len(values) == 0:
        return {f"p{q}": math.nan for q in qs}
    a = np.asarray(values, float)
    return {f"p{q}": float(np.percentile(a, q)) for q in qs} | {"max": float(a.max())}


def _accuracy(seconds: float, seed: int) -> dict:
    from appliances.cn_io.paths import ValveSequencer
    from appliances.common.modbus_map import BlobStatus
    from appliances.plant.core import Plant, PlantConfig
    from appliances.vision_pc.pipeline import BlobPipeline, PipelineParams

    out: dict = {}
    for light in (True, False):
        for path in PATHS:
            for speed in SPEEDS:
                plant = Plant(seed=seed, config=PlantConfig(light_on=light))
                seq = ValveSequencer(path, speed)
                pipe = BlobPipeline(PipelineParams.for_camera(light_on=light))
                tr, frames = [], []
                skip = 2.0 if path == "loop" else 0.0  # the loop's prelude brings the ball to a wall
                for tick in plant.run(skip + seconds, seq.step):
                    tr.append(tick.truth)
                    if tick.t0_ns >= skip * 1e9:
                        frames.extend(tick.frames)
                truth = np.concatenate(tr)
                errs, proc, speeds, n_ok = [], [], [], 0
                for meta, img in frames:
                    r = pipe.process(img)
                    proc.append(r.proc_ns / 1e6)
                    t_mid = (int(meta["t_start_ns"][0]) + int(meta["t_end_ns"][0])) / 2
                    x = np.interp(t_mid, truth["t_ns"], truth["ball_x_mm"])
                    y = np.interp(t_mid, truth["t_ns"], truth["ball_y_mm"])
                    speeds.append(math.hypot(np.interp(t_mid, truth["t_ns"], truth["ball_vx_mm_s"]),
                                             np.interp(t_mid, truth["t_ns"], truth["ball_vy_mm_s"])))
                    if r.status is BlobStatus.OK:
                        n_ok += 1
                        errs.append(math.hypot(r.x_mm - x, r.y_mm - y))
                out[f"{'lit' if light else 'dark'}/{path}/{speed}"] = {
                    "frames": len(frames), "ok_share": n_ok / max(1, len(frames)),
                    "error_mm": _pct(errs), "ball_speed_mm_s": _pct(speeds, (50,)),
                    "pipeline_ms": _pct(proc)}
    return out


def _thread_cpu_s(native_id: int | None) -> float:
    import psutil

    for t in psutil.Process().threads():
        if t.id == native_id:
            return t.user_time + t.system_time
    return math.nan


class _CycleProbe(threading.Thread):
    """A 1 ms periodic thread: how late does it wake (what the POWERLINK cycle would feel)?"""

    def __init__(self, seconds: float) -> None:
        super().__init__(daemon=True, name="cycle-probe")
        self.seconds = seconds
        self.late_us: list[float] = []

    def run(self) -> None:
        period = 1_000_000
        t0 = time.monotonic_ns()
        k = 0
        while time.monotonic_ns() - t0 < self.seconds * 1e9:
            k += 1
            target = t0 + k * period
            d = target - time.monotonic_ns()
            if d > 0:
                time.sleep(d / 1e9)
            self.late_us.append((time.monotonic_ns() - target) / 1000)


def _server(seconds: float, rate_hz: float) -> dict:
    from appliances.common.modbus_map import BlobStatus
    from appliances.mn_panel.modbus_server import VisionModbusServer
    from appliances.vision_pc.modbus_client import PanelLink
    from appliances.vision_pc.pipeline import BlobResult
    from epl.clock import now_ns

    probe_idle = _CycleProbe(min(seconds, 5.0))
    probe_idle.start()
    probe_idle.join()
    with VisionModbusServer("127.0.0.1", 0) as srv:
        res = BlobResult(BlobStatus.OK, 200.0, 150.0, 320.0, 240.0, 2500, 1, 1_000_000)
        link = PanelLink("127.0.0.1", srv.port, keep_rtt=True)
        stop = threading.Event()

        def client() -> None:
            period = 1.0 / rate_hz
            t0 = time.monotonic()
            k = 0
            while not stop.is_set():
                link.exchange(res, k, now_ns())
                k += 1
                d = t0 + k * period - time.monotonic()
                if d > 0:
                    time.sleep(d)

        th = threading.Thread(target=client, daemon=True)
        time.sleep(0.1)
        cpu0 = _thread_cpu_s(srv.native_thread_id)
        req0 = srv.stats.requests
        w0 = time.monotonic()
        th.start()
        probe = _CycleProbe(min(seconds, 5.0))
        probe.start()
        time.sleep(seconds)
        stop.set()
        th.join(2)
        probe.join()
        wall = time.monotonic() - w0
        cpu = _thread_cpu_s(srv.native_thread_id) - cpu0
        reqs = srv.stats.requests - req0
        lat = np.array(srv.latencies_ns()) / 1e3
        link.close()
    return {"rate_hz": rate_hz, "exchanges": link.stats.exchanges,
            "server_thread_cpu_share": cpu / wall, "server_cpu_us_per_exchange": 1e6 * cpu / max(1, link.stats.exchanges),
            "server_requests": reqs,
            "rtt_us": _pct(np.array(link.stats.rtt_ns) / 1e3),
            "latency_modbus_us": _pct(lat),
            "cycle_late_us_idle": _pct(probe_idle.late_us), "cycle_late_us_with_modbus": _pct(probe.late_us)}


def _end_to_end(seconds: float, seed: int, zenoh_port: int) -> dict:
    from appliances.common import bus
    from appliances.common.bus import Key
    from appliances.mn_panel.modbus_server import VisionModbusServer
    from appliances.plant.core import Plant
    from epl.clock import now_ns

    plant = Plant(seed=seed)
    from appliances.cn_io.paths import ValveSequencer

    seq = ValveSequencer("line_x", "medium")
    frames = [f for tick in plant.run(2.0, seq.step) for f in tick.frames]
    ep = f"tcp/127.0.0.1:{zenoh_port}"
    session = bus.open_session(listen=[ep])
    with VisionModbusServer("127.0.0.1", 0) as srv:
        proc = subprocess.Popen([sys.executable, "-m", "appliances.vision_pc", "--connect", ep,
                                 "--modbus-port", str(srv.port), "--log-level", "warning"],
                                stderr=subprocess.PIPE)
        pub = bus.BusPublisher(session, Key.FRAMES)
        try:
            deadline = time.monotonic() + 30
            i = 0
            while srv.stats.updates == 0 and time.monotonic() < deadline:  # until connected
                meta, img = frames[i % len(frames)]
                pub.put([meta, img], t_data_ns=now_ns())
                i += 1
                time.sleep(1 / 64)
            n0 = srv.stats.updates
            t0 = time.monotonic()
            k = 0
            while time.monotonic() - t0 < seconds:
                meta, img = frames[i % len(frames)]
                m = meta.copy()
                m["index"] = i
                pub.put([m, img], t_data_ns=now_ns())
                i += 1
                k += 1
                d = t0 + k / 64 - time.monotonic()
                if d > 0:
                    time.sleep(d)
            time.sleep(0.2)
            lat = np.array(srv.latencies_ns()[-(srv.stats.updates - n0):]) / 1e6 if srv.stats.updates > n0 else []
            sent = k
        finally:
            proc.terminate()
            err = proc.communicate(timeout=10)[1].decode(errors="replace")
            pub.close()
            session.close()
    report = {}
    try:
        report = json.loads(err.strip().splitlines()[-1])
    except (ValueError, IndexError):
        pass
    return {"frames_sent": sent, "results": len(lat), "latency_ms": _pct(lat),
            "vision_pc_pipeline_ms_p50": report.get("proc_ms_p50"),
            "vision_pc_overwritten": report.get("overwritten")}


def _median_of(runs: list[dict], path: tuple[str, ...]) -> float:
    vals = []
    for r in runs:
        v = r
        for k in path:
            v = v[k]
        vals.append(v)
    return statistics.median(vals)


@click.command()
@click.option("--json", "as_json", is_flag=True, help="machine-readable output")
@click.option("--accuracy-seconds", type=click.FloatRange(min=0.5), default=2.0, show_default=True,
              help="plant seconds per path/speed/light run")
@click.option("--duration", type=click.FloatRange(min=1.0), default=10.0, show_default=True,
              help="seconds of 64 Hz traffic per server / end-to-end run")
@click.option("--runs", type=click.IntRange(min=1), default=3, show_default=True)
@click.option("--seed", type=int, default=3, show_default=True)
@click.option("--zenoh-port", type=click.IntRange(1024, 65535), default=17448, show_default=True,
              help="loopback port of the frame replay (not 7447: a cell may run)")
@click.option("--skip-accuracy", is_flag=True, help="only the server and end-to-end parts")
def command(as_json: bool, accuracy_seconds: float, duration: float, runs: int, seed: int,
            zenoh_port: int, skip_accuracy: bool) -> None:
    """Frame-camera path: accuracy vs truth, pipeline time, Modbus server cost, latency."""
    import cv2

    cv2.setNumThreads(1)  # as the vision PC process runs it
    result: dict = {"runs": runs, "duration_s": duration, "machine": "2 shared cores, noisy"}
    if not skip_accuracy:
        result["accuracy"] = _accuracy(accuracy_seconds, seed)
    result["server"] = [_server(duration, 64.0) for _ in range(runs)]
    result["end_to_end"] = [_end_to_end(duration, seed, zenoh_port) for _ in range(runs)]
    if as_json:
        click.echo(json.dumps(result, indent=2))
        return
    for name, a in result.get("accuracy", {}).items():
        click.echo(f"{name:20s} ok {100 * a['ok_share']:5.1f} %  error p50 {a['error_mm']['p50']:.2f} "
                   f"p99 {a['error_mm']['p99']:.2f} mm  speed p50 {a['ball_speed_mm_s']['p50']:.0f} mm/s  "
                   f"pipeline p50 {a['pipeline_ms']['p50']:.2f} p99 {a['pipeline_ms']['p99']:.2f} ms")
    s = result["server"]
    click.echo(f"server @64 Hz: thread CPU {100 * _median_of(s, ('server_thread_cpu_share',)):.2f} % of a core, "
               f"{_median_of(s, ('server_cpu_us_per_exchange',)):.0f} µs/exchange, RTT p50 "
               f"{_median_of(s, ('rtt_us', 'p50')):.0f} µs p99 {_median_of(s, ('rtt_us', 'p99')):.0f} µs; "
               f"1 ms cycle late p99 idle {_median_of(s, ('cycle_late_us_idle', 'p99')):.0f} µs, with Modbus "
               f"{_median_of(s, ('cycle_late_us_with_modbus', 'p99')):.0f} µs")
    e = result["end_to_end"]
    click.echo(f"frame ts -> usable in panel: p50 {_median_of(e, ('latency_ms', 'p50')):.2f} ms, "
               f"p99 {_median_of(e, ('latency_ms', 'p99')):.2f} ms (median of {runs} runs)")
