"""The cell's self-score: tracking error, sensor-to-actuator latency, data rates, CPU, NMT.

Sources, each measured where it happens:

* tracking error: the plant's ground truth (ball and TCP, 1 kHz) recorded by the scorer;
* latency: the sensor timestamp each PReq to the drive carries (``SensorStamp_U64``, copied by
  the panel from the camera's PRes or the vision PC's Modbus result) against the kernel
  timestamp of that PReq in the segment capture, i.e. sensor data → the frame that carries the
  resulting target to the drive. Without a capture, the panel's own figure
  (``mn_panel.latency.npz``, else the summary in ``mn_panel.app.json``: stamp → PReq handed to
  the socket). Over the same window as the tracking error (from ``settle_s`` after the first
  truth record); the boot's transients (the light coming on floods the event camera) are
  reported apart, as ``before_window``;
* data rates: the plant's byte counts of the sensor streams (via the scorer), the camera's
  LDSI output count, and what each path puts on its network (the camera's PRes on POWERLINK, the vision PC's
  Modbus/TCP exchanges);
* CPU: the orchestrator's samples of every appliance's process tree;
* the algorithms' own cost, apart from each appliance's bus, POWERLINK or Modbus work: thread
  CPU time around the event path's hot-pixel mask + LDSI + tracker (``cn_camera.app.json``) and
  around the frame path's OpenCV pipeline (``vision_pc.status.json``), per second and per
  position delivered;
* where the event path's latency goes, per delivered position: the camera's stamps (plant
  batching, bus, camera, wait for its PReq) and the panel's (its PRes in -> the drive's PReq
  out, the panel step);
* nodes: the final NMT state in each node's status file.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from appliances.common.events import EVENT_DTYPE
from appliances.mn_panel.latency import HIST_EDGES_US

#: an Ethernet frame carrying a POWERLINK PRes of the camera (padded to the minimum) + FCS
POWERLINK_FRAME_OVERHEAD = 14 + 4
#: one Modbus/TCP exchange of the vision PC: FC 23 writing 14 and reading 10 registers,
#: request + response, with their TCP/IPv4/Ethernet headers
MODBUS_EXCHANGE_BYTES = (7 + 1 + 9 + 28) + (7 + 1 + 1 + 20) + 2 * (20 + 20 + 14 + 4)


def _json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _stats(v: np.ndarray, rms: bool = False) -> dict[str, float | int | None]:
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"n": 0, "rms" if rms else "p50": None, "p95": None, "p99": None, "max": None}
    out: dict[str, float | int | None] = {"n": int(v.size)}
    if rms:
        out["rms"] = float(np.sqrt(np.mean(v ** 2)))
    out.update(p50=float(np.percentile(v, 50)), p95=float(np.percentile(v, 95)),
               p99=float(np.percentile(v, 99)), max=float(v.max()))
    return out


def tracking_error(truth: np.ndarray, settle_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Time (s from the first record) and TCP-to-ball distance (mm) after ``settle_s``."""
    if truth.size == 0:
        return np.zeros(0), np.zeros(0)
    t = (truth["t_ns"] - truth["t_ns"][0]) / 1e9
    err = np.hypot(truth["tcp_x_mm"] - truth["ball_x_mm"], truth["tcp_y_mm"] - truth["ball_y_mm"])
    keep = t >= settle_s
    return t[keep], err[keep].astype(float)


#: the ball moves / lies still above / below these speeds (mm/s) for the split error figures
MOVING_MM_S, STILL_MM_S = 50.0, 5.0


def error_by_motion(truth: np.ndarray, settle_s: float) -> dict[str, dict]:
    """Tracking error split by what the ball does: moving (> 50 mm/s) and still (< 5 mm/s)."""
    if truth.size == 0:
        return {"moving": _stats(np.zeros(0)), "still": _stats(np.zeros(0))}
    t = (truth["t_ns"] - truth["t_ns"][0]) / 1e9
    keep = t >= settle_s
    err = np.hypot(truth["tcp_x_mm"] - truth["ball_x_mm"],
                   truth["tcp_y_mm"] - truth["ball_y_mm"])[keep].astype(float)
    speed = np.hypot(truth["ball_vx_mm_s"], truth["ball_vy_mm_s"])[keep]
    return {"moving": _stats(err[speed > MOVING_MM_S]), "still": _stats(err[speed < STILL_MM_S])}


def capture_latency(pcap: Path, drive_node: int = 2) -> dict[str, np.ndarray]:
    """Sensor stamp → PReq to the drive, from the segment capture, one value per new stamp:
    ``latency_ms``, and ``t_ns`` when that PReq went (capture time, CLOCK_REALTIME)."""
    from appliances.cn_drive.process_data import LAYOUT
    from epltools.pcap import read_pcap

    off = 0
    for v in LAYOUT.rpdo:
        if v.name == "SensorStamp_U64":
            break
        off += v.data_type.bits // 8
    else:
        return {"t_ns": np.zeros(0, np.int64), "latency_ms": np.zeros(0)}
    ts, lat, last = [], [], 0
    with open(pcap, "rb") as f:
        for rec in read_pcap(f):
            d = rec.data
            # Ethernet 14 + PReq header 10: MessageType 0x03 to the drive
            if len(d) < 24 + off + 8 or d[14] & 0x7F != 0x03 or d[15] != drive_node:
                continue
            stamp = int.from_bytes(d[24 + off:24 + off + 8], "little")
            if stamp and stamp != last:
                last = stamp
                ts.append(rec.t_ns)
                lat.append((rec.t_ns - stamp) / 1e6)
    return {"t_ns": np.array(ts, np.int64), "latency_ms": np.array(lat)}


def _samples(path: Path) -> dict[str, np.ndarray] | None:
    """An appliance's saved per-sample figures (``NAME.latency.npz``), or None."""
    try:
        with np.load(path) as d:
            return {k: d[k] for k in d.files}
    except (OSError, ValueError):
        return None


def _window(samples: dict[str, np.ndarray], start_ns: int | None) -> tuple[dict, dict]:
    """The samples from ``start_ns`` on (all, if None), and those before it."""
    t = samples["t_ns"]
    keep = np.ones(len(t), bool) if start_ns is None else t >= start_ns
    return ({k: v[keep] for k, v in samples.items()},
            {k: v[~keep] for k, v in samples.items()})


def _before(v_ms: np.ndarray) -> dict:
    """The boot's samples, left out of the window: how many, and the largest (ms)."""
    return {"n": int(v_ms.size), "max": float(v_ms.max()) if v_ms.size else None}


#: the event path's latency parts, in the order they accrue (camera's, then the panel's)
LATENCY_PARTS = ("plant_batching", "bus", "camera", "wait_for_preq", "panel_step")


def algorithm_cost(cam: dict, vision: dict, cpu_percent: dict[str, float]) -> dict:
    """Per path, the algorithm's own CPU (µs per second, % of a core, µs per position
    delivered) beside its appliance's whole process and the difference (node, bus, process)."""
    out = {}
    for path, name, what, fig in (
            ("event", "cn_camera", "hot-pixel mask + LDSI + tracker", cam.get("algorithm")),
            ("frame", "vision_pc", "OpenCV blob pipeline", vision.get("algorithm"))):
        up = (fig or {}).get("uptime_s") or (cam.get("uptime_s") if path == "event" else None)
        if not fig or not up:
            continue
        per_s = fig["cpu_ns"] / 1000 / up
        proc = cpu_percent.get(name)
        out[path] = {"appliance": name, "algorithm": what, "cpu_us_per_s": per_s,
                     "percent_of_core": per_s / 1e4,
                     "cpu_us_per_position": fig.get("cpu_us_per_position"),
                     "positions_per_s": fig.get("positions_delivered", 0) / up,
                     "process_percent": proc,
                     "overhead_percent": None if proc is None else proc - per_s / 1e4,
                     **({"stage_share": fig["stage_share"]} if "stage_share" in fig else {})}
    return out


def latency_breakdown(cam: dict, panel_lat: dict, cam_samples: dict | None = None,
                      panel_samples: dict | None = None) -> dict:
    """The event path's latency parts (ms, p50 / p99 / max over the delivered positions): from
    the saved samples of the window where there are some, else from the app statuses."""
    if cam_samples is not None and panel_samples is not None:
        out = {}
        arrival = panel_samples["arrival_ns"]
        parts = {k: cam_samples[k] for k in LATENCY_PARTS if k in cam_samples}
        parts["panel_step"] = arrival[arrival >= 0]
        for k in LATENCY_PARTS:
            v = parts.get(k)
            if v is not None and v.size:
                st = _stats(v / 1e6)
                out[k] = {"n": st["n"], **{q: st[q] for q in ("p50", "p99", "max")}}
        return out
    parts = dict(cam.get("latency_parts_us") or {})
    parts["panel_step"] = panel_lat.get("arrival_to_preq_us") or {}
    out = {}
    for k in LATENCY_PARTS:
        v = parts.get(k) or {}
        if v.get("n"):
            out[k] = {"n": v["n"], **{q: v[q] / 1000 for q in ("p50", "p99", "max") if q in v}}
    return out


def build(run_dir: Path, *, source: str, cpu_percent: dict[str, float], settle_s: float = 5.0,
          capture: Path | None = None) -> tuple[dict, dict]:
    """The report JSON and the arrays the picture needs."""
    score = _json(run_dir / "score.json")
    try:
        truth = np.load(run_dir / "score.npz")["truth"]
    except (OSError, KeyError, ValueError):
        truth = np.zeros(0)
    t, err = tracking_error(truth, settle_s)
    # the latency's window is the tracking error's: from settle_s after the first truth record
    start = int(truth["t_ns"][0]) + int(settle_s * 1e9) if truth.size else None
    lat, lat_before = np.zeros(0), np.zeros(0)
    if capture and capture.exists():
        inside, outside = _window(capture_latency(capture), start)
        lat, lat_before = inside["latency_ms"], outside["latency_ms"]
    panel = _json(run_dir / "mn_panel.app.json")
    panel_latency = panel.get("loop", {}).get("latency", {})
    panel_lat = panel_latency.get("sensor_to_preq_us", {})
    panel_samples = _samples(run_dir / "mn_panel.latency.npz")
    cam_samples = _samples(run_dir / "cn_camera.latency.npz")
    panel_before = np.zeros(0)
    if panel_samples is not None:
        panel_samples, before = _window(panel_samples, start)
        panel_before = before["sensor_ns"] / 1e6
    if cam_samples is not None:
        cam_samples, _ = _window(cam_samples, start)
    # without a capture the picture draws the panel's own distribution of the same samples
    hist = panel_latency.get("sensor_to_preq_hist") or {}
    lat_hist = (np.asarray(hist.get("edges_us", []), float) / 1000,
                np.asarray(hist.get("counts", []), float)) if not lat.size else None
    if lat.size:
        latency = {"from": "capture: sensor stamp → PReq to the drive (kernel time)",
                   **_stats(lat)}
        if start is not None:
            latency["before_window"] = _before(lat_before)
    elif panel_samples is not None and panel_samples["sensor_ns"].size:
        v = panel_samples["sensor_ns"] / 1e6
        latency = {"from": "panel: sensor stamp → PReq handed to the socket", **_stats(v),
                   "before_window": _before(panel_before)}
        edges = np.asarray(HIST_EDGES_US, float) / 1000
        lat_hist = (edges, np.histogram(np.clip(v, edges[0], edges[-1]), edges)[0].astype(float))
    else:
        latency = {"from": "panel: sensor stamp → PReq handed to the socket",
                   "n": panel_lat.get("n", 0),
                   **{k: (panel_lat[k] / 1000 if panel_lat.get(k) is not None else None)
                      for k in ("p50", "p99", "max")}}
    wall = float(score.get("wall_s") or 1.0)
    cam = _json(run_dir / "cn_camera.app.json")
    vision = _json(run_dir / "vision_pc.status.json")
    mn = _json(run_dir / "mn_panel.status.json")
    cycles_per_s = mn.get("counters", {}).get("cycles", 0) / wall
    rates = score.get("rates_bytes_per_s", {})
    data_rate = {
        "raw_events": float(rates.get("events", 0.0)),
        "ldsi_output": cam.get("events_out", 0) * EVENT_DTYPE.itemsize / wall,
        "frames": float(rates.get("frames", 0.0)),
        # what each path puts on its network to reach the panel
        "event_path_powerlink": cycles_per_s * (46 + POWERLINK_FRAME_OVERHEAD),
        "frame_path_modbus": vision.get("link", {}).get("exchanges", 0)
        * MODBUS_EXCHANGE_BYTES / wall,
    }
    nodes = {}
    for name, nid in (("cn_camera", 1), ("cn_drive", 2), ("cn_io", 3), ("mn_panel", 240)):
        st = _json(run_dir / f"{name}.status.json")
        if st:
            nodes[str(nid)] = st.get("state")
    report = {
        "source": source,
        "duration_s": wall,
        "tracking_error_mm": _stats(err, rms=True),
        "tracking_error_by_motion_mm": error_by_motion(truth, settle_s),
        "latency_ms": latency,
        "data_rate_bytes_per_s": data_rate,
        "cpu_percent": cpu_percent,
        "nodes": nodes,
        "algorithm_cost": algorithm_cost(cam, vision, cpu_percent),
        "latency_breakdown_ms": latency_breakdown(cam, panel_latency, cam_samples,
                                                  panel_samples) if source == "event" else {},
        "panel": {k: panel.get("loop", {}).get(k) for k in (
            "samples_used", "stale_cycles", "no_data_cycles", "out_of_workspace")},
        "raw_events_per_s": score.get("raw_events", 0) / float(score.get("sensor_output_s")
                                                              or wall),
        "settle_s": settle_s,
    }
    return report, {"truth": truth, "t": t, "err": err, "latency_ms": lat,
                    "latency_hist_ms": lat_hist}


def picture(path: Path, report: dict, arrays: dict) -> None:
    """Ball and TCP trajectories, the error over time, the latency histogram."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    truth = arrays["truth"]
    fig, ax = plt.subplots(1, 4, figsize=(20, 4.5))
    if truth.size:
        ax[0].plot(truth["ball_x_mm"], truth["ball_y_mm"], lw=0.8, label="ball (truth)")
        ax[0].plot(truth["tcp_x_mm"], truth["tcp_y_mm"], lw=0.8, label="robot TCP")
    ax[0].set(xlim=(0, 400), ylim=(0, 300), aspect="equal", xlabel="x (mm)", ylabel="y (mm)",
              title=f"table, source: {report['source']}")
    if truth.size:
        ax[0].legend(loc="upper right", fontsize=8)
    else:
        _no_data(ax[0], "no ground truth")
    if arrays["err"].size:
        ax[1].plot(arrays["t"], arrays["err"], lw=0.6)
    else:
        _no_data(ax[1], "no ground truth after the settle time")
    e = report["tracking_error_mm"]
    ax[1].set(xlabel="time (s)", ylabel="TCP to ball (mm)",
              title=f"tracking error: RMS {e.get('rms') or float('nan'):.1f} mm")
    lat, hist = arrays["latency_ms"], arrays.get("latency_hist_ms")
    if lat.size:
        ax[2].hist(lat[np.isfinite(lat)], bins=60)
    elif hist is not None and hist[1].sum():
        edges, counts = hist
        used = np.flatnonzero(counts)
        lo, hi = used[0], used[-1] + 1  # the bins that hold samples
        ax[2].stairs(counts[lo:hi], edges[lo:hi + 1], fill=True)
        ax[2].set_xscale("log")
    else:
        _no_data(ax[2], "no latency samples")
    la = report["latency_ms"]
    ax[2].set(xlabel="sensor → actuator PReq (ms)", ylabel="samples",
              title=f"latency p50 {la.get('p50') or float('nan'):.2f} ms, "
                    f"p99 {la.get('p99') or float('nan'):.2f} ms")
    breakdown_panel(ax[3], report)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _no_data(ax, why: str) -> None:
    """An empty panel says why, rather than showing bare axes."""
    ax.text(0.5, 0.5, why, ha="center", va="center", transform=ax.transAxes, color="0.4")


def breakdown_panel(ax, report: dict) -> None:
    """Stacked bars: the event path's latency parts at p50 and at p99, beside the total."""
    parts = report.get("latency_breakdown_ms") or {}
    la = report.get("latency_ms") or {}
    if not parts:
        _no_data(ax, "latency breakdown: event source only")
        return
    for i, q in enumerate(("p50", "p99")):
        bottom = 0.0
        for k in LATENCY_PARTS:
            v = (parts.get(k) or {}).get(q)
            if v is None:
                continue
            ax.bar(i, v, 0.6, bottom=bottom, label=k if i == 0 else None,
                   color=f"C{LATENCY_PARTS.index(k)}")
            bottom += v
        if la.get(q) is not None:
            ax.plot([i - 0.4, i + 0.4], [la[q]] * 2, "k--", lw=1,
                    label="measured total" if i == 0 else None)
    ax.set_xticks([0, 1], ["p50 of each part", "p99 of each part"])
    ax.set(ylabel="ms", title="where the event latency goes")
    ax.legend(fontsize=7, loc="upper left")


def table(report: dict) -> str:
    """A readable summary for the terminal."""
    e, la, r = report["tracking_error_mm"], report["latency_ms"], report["data_rate_bytes_per_s"]

    def f(v, fmt="{:.2f}"):
        return "-" if v is None else fmt.format(v)

    lines = [
        f"source {report['source']}, {report['duration_s']:.1f} s "
        f"(first {report['settle_s']:.0f} s not scored)",
        f"tracking error (mm)   RMS {f(e.get('rms'))}  p95 {f(e.get('p95'))}  "
        f"max {f(e.get('max'))}  ({e.get('n', 0)} samples)",
        "  ball moving > 50 mm/s  p50 {}  p95 {};  ball still  p50 {}  p95 {}".format(
            *(f((report.get("tracking_error_by_motion_mm") or {}).get(m, {}).get(q))
              for m in ("moving", "still") for q in ("p50", "p95"))),
        f"latency (ms)          p50 {f(la.get('p50'))}  p99 {f(la.get('p99'))}  "
        f"max {f(la.get('max'))}  [{la.get('from', '')}]"
        + (f"; before the window: {la['before_window']['n']} samples, max "
           f"{f(la['before_window']['max'])}" if (la.get("before_window") or {}).get("n")
           else ""),
        "data rates (kB/s)     " + "  ".join(f"{k} {v / 1000:.1f}" for k, v in r.items()),
        "CPU (% of a core)     " + "  ".join(f"{k} {v:.0f}"
                                            for k, v in report["cpu_percent"].items()),
        "nodes                 " + "  ".join(f"{k}:{v}" for k, v in report["nodes"].items()),
    ]
    for path, a in (report.get("algorithm_cost") or {}).items():
        lines.append(
            f"algorithm, {path} path  {a['algorithm']}: {a['cpu_us_per_s']:.0f} CPU-µs/s "
            f"({a['percent_of_core']:.1f} % of a core), {f(a['cpu_us_per_position'], '{:.1f}')}"
            f" µs per position ({a['positions_per_s']:.0f}/s); {a['appliance']} process "
            f"{f(a['process_percent'], '{:.0f}')} %")
    parts = report.get("latency_breakdown_ms") or {}
    if parts:
        lines.append("latency parts p50/p99 (ms)  " + "  ".join(
            f"{k} {f(v.get('p50'))}/{f(v.get('p99'))}" for k, v in parts.items()))
    return "\n".join(lines)
