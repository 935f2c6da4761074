"""The HMI's snapshot of the cell: built in the HMI thread from what the panel shows
(PanelApp's read API: plain reads of the values the cycle keeps, no lock the cycle takes).

A read may see one cycle's value next to the previous cycle's; for a display at 30 Hz that is
fine. The costly figures (percentiles over the latency rings) are recomputed at most every
SLOW_S seconds, with numpy over the rings' buffers, so the HMI thread holds the GIL for short
stretches only (the cycle thread waits for the GIL whenever the HMI thread runs Python).
"""
from __future__ import annotations

import collections
import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from appliances.cn_io.process_data import RelayState
from appliances.common.geometry import TABLE_X_MM, TABLE_Y_MM, VALVES
from appliances.mn_panel.objects import Motion, PanelError, Source
from epl.dll.ring import order_stats

if TYPE_CHECKING:
    from appliances.mn_panel.app import PanelApp

#: percentile figures are refreshed this often (the 30 Hz stream repeats the last ones between)
SLOW_S = 0.5


def _pct_us(buf: np.ndarray) -> dict[str, float]:
    """ns samples -> n, p50, p99, max in µs to 0.1: the ranks the status files use
    (epl.dll.ring.order_stats), so the HMI and `eplcell latency` show the same figures."""
    st = order_stats(buf)
    return {"n": st["n"], "p50": round(st["p50"], 1), "p99": round(st["p99"], 1),
            "max": round(st["max"], 1)}


def _enum_name(enum: Any, value: int) -> str:
    try:
        return enum(value).name
    except ValueError:
        return str(value)


def _xy(p: tuple[float, float]) -> list[float]:
    return [round(p[0], 1), round(p[1], 1)]


class StateBuilder:
    """``snapshot()`` -> a small JSON-able dict; one instance per HMI server."""

    def __init__(self, app: "PanelApp") -> None:
        self.app = app
        self._slow: dict[str, Any] = {}
        self._slow_t = 0.0
        g = app.geometry
        self.geometry = {"table_mm": [TABLE_X_MM, TABLE_Y_MM], "D": g.D, "L1": g.L1, "L2": g.L2,
                         "motor1": [g.motor1_table_x, g.motor1_table_y],
                         "motor2": [g.motor1_table_x + g.D, g.motor1_table_y],
                         "valves": [[v.x_mm, v.y_mm, v.dir_x, v.dir_y] for v in VALVES]}
        #: the HMI's change log (the last few, newest last), also in the panel's log
        self.changes: collections.deque[dict[str, Any]] = collections.deque(maxlen=32)

    # -- pieces --------------------------------------------------------------------------------
    def _slow_figures(self) -> dict[str, Any]:
        now = time.monotonic()
        if now - self._slow_t < SLOW_S and self._slow:
            return self._slow
        self._slow_t = now
        n, sensor, arrival = self.app.latency_ns()
        self._slow = {"latency": {"samples": n, "sensor_to_preq_us": _pct_us(sensor),
                                  "arrival_to_preq_us": _pct_us(arrival[arrival >= 0])},
                      "pres_latency_us": {str(node): _pct_us(r) for node, r
                                          in self.app.pres_latency_ns().items()}}
        return self._slow

    def _ball_event(self) -> dict[str, Any] | None:
        b = self.app.ball_event()
        if b is None:
            return None
        return {"x": round(b.x_mm, 1), "y": round(b.y_mm, 1),
                "px": [round(b.px, 2), round(b.py, 2)], "valid": b.valid, "stamp_ns": b.stamp_ns}

    def _ball_frame(self) -> dict[str, Any] | None:
        last = self.app.ball_frame()
        if last is None:
            return None
        fix, stale = last
        if not (math.isfinite(fix.x_mm) and math.isfinite(fix.y_mm)):
            return None
        return {"x": round(fix.x_mm, 1), "y": round(fix.y_mm, 1), "stale": stale,
                "stamp_ns": fix.frame_ts_ns}

    def _robot(self) -> dict[str, Any] | None:
        pose = self.app.arm_pose()
        if pose is None:
            return None
        (xi, sigma), tcp = pose
        g = self.app.geometry
        m1x, m1y = g.motor1_table_x, g.motor1_table_y
        e1 = (m1x + g.L1 * math.cos(xi), m1y + g.L1 * math.sin(xi))
        e2 = (m1x + g.D + g.L1 * math.cos(sigma), m1y + g.L1 * math.sin(sigma))
        return {"angles_deg": [round(math.degrees(xi), 2), round(math.degrees(sigma), 2)],
                "elbow1": _xy(e1), "elbow2": _xy(e2), "tcp": _xy(tcp) if tcp else None}

    # -- the snapshot --------------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        app = self.app
        out: dict[str, Any] = {"t_ns": time.time_ns(), "geometry": self.geometry,
                               "changes": list(self.changes)[-8:]}
        net = app.network()
        if net is None or not app.started:
            out["mn"] = None
            return out
        out.update(net)
        c, s, lf = app.command(), app.status(), app.loop_figures()
        out["command"] = {
            "source": _enum_name(Source, c["Source_U8"]).lower(),
            "manual": [c["ManualX_I32"] / 1000, c["ManualY_I32"] / 1000],
            "path": c["Path_U8"], "speed": c["Speed_U8"], "light": c["Light_U8"],
            "drive_enable": c["DriveEnable_U8"],
            "motion": _enum_name(Motion, c["MotionMode_U8"]).lower()}
        out["loop"] = {"cycles": lf["cycles"], "samples_used": s["SamplesUsed_U32"],
                       "out_of_workspace": s["OutOfWorkspace_U32"],
                       "stale_cycles": s["StaleCycles_U32"],
                       "last_error": _enum_name(PanelError, s["LastError_U8"]),
                       "last_error_text": lf["last_error_text"],
                       "drive_states": [s["DriveState1_U8"], s["DriveState2_U8"]],
                       "homed": s["DriveHomed_U8"]}
        out["target"] = [s["TargetX_I32"] / 1000, s["TargetY_I32"] / 1000]
        out["ball_event"] = self._ball_event()
        out["ball_frame"] = self._ball_frame()
        out["robot"] = self._robot()
        out["safety"] = {"relay": _enum_name(RelayState, s["SafetyState_U8"]),
                         "inputs": s["Inputs_U8"]}
        vision = app.vision_parameters()
        if vision is not None:
            out["vision"] = vision
        out.update(self._slow_figures())
        out["camera"] = app.camera_counters()
        return out
