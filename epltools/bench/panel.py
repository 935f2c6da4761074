"""`eplcell bench panel`: what the panel's application costs the MN per cycle (µs).

Measured in-process on the real objects (the panel's dictionary, the CNs' layouts, the control
loop, the MN binding), each call timed on its own with perf_counter_ns:

* ``step_event_new``: the loop with a NEW event camera sample every cycle (the ball moving
  on a circle over the table): calibration + IK + drive and io commands; the worst case of
  the event path, which gives a sample per cycle while the ball moves;
* ``step_hold``: the same sample again (nothing new: age check, commands, no IK);
* ``step_frame_new``: a new frame-path result every call (a VisionFix, as the Modbus server
  gives), i.e. the 64 fps path at its busiest;
* ``cycle_hook``: the MN binding's whole per-cycle hook with the loop inside: the three CNs'
  RPDO unpack, the loop (new event sample), the three TPDO packs, the SDO client tick;
* ``ik``: the IK alone, for reference.
"""
from __future__ import annotations

import json
import math
import statistics
import time
from typing import Callable

import numpy as np

from appliances.common.geometry import BALL_RADIUS_MM, EVENT_CAMERA
from epl.dll.ring import order_stats


def _timed(fn: Callable[[int], None], n: int) -> list[int]:
    clock = time.perf_counter_ns
    out = [0] * n
    for i in range(n):
        t0 = clock()
        fn(i)
        out[i] = clock() - t0
    return out


def _summary(ns: list[int]) -> dict[str, float]:
    st = order_stats(np.asarray(ns, dtype=np.int64))
    return {k: st[k] for k in ("p50", "p99", "max", "mean")}


def benchmark(cycles: int = 20_000, repeats: int = 5) -> dict:
    from appliances.mn_panel.app import PanelApp, PanelConfig
    from appliances.mn_panel.control import camera_px_per_unit
    from appliances.mn_panel.modbus_server import VisionFix
    from appliances.common.modbus_map import BlobStatus
    from appliances.mn_panel.objects import Source, cmd_key
    from appliances.mn_panel.peers import ROLES
    from epl.device import MnDevice
    from epl.dll.mn import MnConfig
    from epl.runtime.process import cn_specs_from_od
    from epl.pdo import TxPdo
    from epl.transport.memory import MemoryHub

    app = PanelApp(PanelConfig(modbus_host=None), (1, 2, 3))
    od = app.build_od(1000)
    hub = MemoryHub()
    device = MnDevice(hub.attach(240), cn_specs_from_od(od, (1, 2, 3)), MnConfig(), od)
    mn = device.mn
    app.attach(device)
    loop = app.loop
    assert loop is not None
    v = loop.values
    for ax, k in zip(loop.axes, ("sw1", "sw2")):  # as if enabled and homed
        ax.homed = True
        v[loop.drv[k]] = 0x0027
    cam = app.peers["cn_camera"]
    scale = camera_px_per_unit(cam)
    # a circle over the table, one point per cycle, as the camera would send it
    pts = []
    for i in range(1000):
        a = 2 * math.pi * i / 1000
        u, vv = EVENT_CAMERA.table_to_pixel(200 + 120 * math.cos(a), 150 + 90 * math.sin(a),
                                            BALL_RADIUS_MM)
        pts.append((round(float(u) / scale), round(float(vv) / scale)))
    kx, ky, ks = loop.cam["x"], loop.cam["y"], loop.cam["stamp"]
    if loop.cam["valid"] is not None:
        v[loop.cam["valid"]] = 1
    clock = loop.clock

    def event_new(i: int) -> None:
        v[kx], v[ky] = pts[i % 1000]
        v[ks] = clock() - 1_000_000
        loop.step()

    def hold(i: int) -> None:
        loop.step()

    fixes = [VisionFix(200 + 120 * math.cos(i / 50), 150 + 90 * math.sin(i / 50), 0,
                       BlobStatus.OK, 0) for i in range(1000)]
    current = [fixes[0]]
    loop.frame_source = lambda: current[0]

    def frame_new(i: int) -> None:
        t = clock()
        current[0] = fixes[i % 1000]._replace(frame_ts_ns=t - 5_000_000, received_ns=t)
        loop.step()

    # the whole hook: each CN's PRes payload as its TPDO would pack it
    payloads = {p.node_id: (cod := p.dictionary(), TxPdo(cod, 0))
                for p in app.peers.values()}
    cam_od, cam_tx = payloads[cam.node_id]
    cam_keys = {r: (var.index, var.sub) for r in ("x", "y", "stamp")
                for var in (cam.var(ROLES["cn_camera"][r]),)}
    hook = mn.hooks.on_cycle[0]
    for node, (cod, tx) in payloads.items():
        mn.cns[node].rpdo = tx.pack()

    def cycle_hook(i: int) -> None:
        cv = cam_od.values
        cv[cam_keys["x"]], cv[cam_keys["y"]] = pts[i % 1000]
        cv[cam_keys["stamp"]] = clock() - 1_000_000
        view = mn.cns[cam.node_id]
        view.rpdo, view.rpdo_t_ns = cam_tx.pack(), i + 1  # packing = the CN's work, included
        for node in (2, 3):
            mn.cns[node].rpdo_t_ns = i + 1
        hook(mn)

    def ik(i: int) -> None:
        a = i / 100
        app.kin.inverse(200 + 120 * math.cos(a), 150 + 90 * math.sin(a))

    cases = {"step_event_new": (Source.EVENT, event_new), "step_hold": (Source.EVENT, hold),
             "step_frame_new": (Source.FRAME, frame_new),
             "cycle_hook": (Source.EVENT, cycle_hook), "ik": (Source.EVENT, ik)}
    out: dict = {"cycles": cycles, "repeats": repeats, "cases": {}}
    for name, (src, fn) in cases.items():
        od.set(*cmd_key("Source_U8"), int(src))
        runs = []
        for _ in range(repeats):
            _timed(fn, 500)  # warm up
            runs.append(_summary(_timed(fn, cycles)))
        out["cases"][name] = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
        out["cases"][name]["runs"] = runs
    assert loop.counters.out_of_workspace == 0, loop.last_error_text
    out["samples_used"] = loop.counters.samples_used
    return out


def __getattr__(name: str):  # PEP 562: click only for the CLI
    if name == "command":
        return _command()
    raise AttributeError(name)


def _command():
    import click

    @click.command("panel")
    @click.option("--cycles", type=click.IntRange(100, 10_000_000), default=20_000,
                  show_default=True)
    @click.option("--repeats", type=click.IntRange(1, 100), default=5, show_default=True)
    @click.option("--json", "as_json", is_flag=True, help="print one JSON object")
    def command(cycles: int, repeats: int, as_json: bool) -> None:
        """Per-cycle cost of the panel's control loop and MN hook (µs)."""
        r = benchmark(cycles, repeats)
        if as_json:
            click.echo(json.dumps(r))
            return
        click.echo(f"{cycles} calls x {repeats} runs, median of the runs' figures (µs):")
        for name, c in r["cases"].items():
            click.echo(f"  {name:16s} p50 {c['p50']:7.2f}  p99 {c['p99']:7.2f}  "
                       f"max {c['max']:8.1f}  mean {c['mean']:6.2f}")

    return command
