"""The panel application assembled: the MN's dictionary, the control loop, the Modbus server,
the app status file; and the small API an operator interface (the HMI, hmi/) uses: what it may
show and the changes it may make. ``python -m appliances.mn_panel`` (``__main__``) is a thin CLI
over this.

Threads: the MN's cycle (the control loop runs inside it, in on_process_data); the Modbus/TCP
server (its own thread and asyncio loop; the cycle only reads its latest result, one tuple);
the status writer (``mn_panel.app.json`` next to the status file, 4 times a second: statistics
and OD status figures are computed there, never in the cycle); the control socket
(epl.runtime.control); the HMI's threads, which only call the API below. The panel needs no
zenoh session: everything it exchanges goes over POWERLINK and Modbus/TCP.

The API's reads are plain reads of what the cycle keeps (one dict read of the MN's dictionary,
one attribute of the MN): no lock the cycle takes; a read may see one cycle's value next to the
previous cycle's, which a display does not mind. Its changes go where the cell keeps them: the
panel's command record 0x2000 (with the dictionary's limits, as an SDO write), the camera's
LDSI_Preset_U8 by SDO, the Modbus server's parameter registers.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Mapping, NamedTuple

import numpy as np

from appliances.cn_drive.process_data import from_units
from appliances.common.fivebar import FiveBarGeometry
from appliances.mn_panel.control import PanelLoop
from appliances.mn_panel.kinematics import Kinematics
from appliances.mn_panel.latency import LatencyRecorder
from appliances.mn_panel.modbus_server import VisionFix
from appliances.mn_panel.objects import (COMMAND_NAMES, STATUS_SUB, Motion, Source, cmd_key,
                                         panel_entries, status_key)
from appliances.mn_panel.peers import Peer, configure_mirrors, load_peers, mirror_entries
from epl.device import MnAppHooks, MnDevice
from epl.dll.mn import ManagingNode
from epl.od import ObjectDictionary
from epl.profiles import node_profile
from epl.runtime.status import StatusWriter, app_status_path
from epl.sdo.errors import SdoConnectionClosed

log = logging.getLogger("mn_panel")
#: a transfer cut by a CN reboot is tried again, as epl.runtime.control does
SDO_ATTEMPTS = 3


@dataclass(frozen=True)
class PanelConfig:
    source: Source = Source.EVENT
    path: int = 1  # 0 = valves off
    speed: int = 1  # 0 low, 1 medium, 2 high
    light: int = 1
    motion: Motion = Motion.CYCLIC  # how the drive follows (0x2000/12)
    geometry: FiveBarGeometry = FiveBarGeometry()
    modbus_host: str | None = "127.0.0.1"  # None: no Modbus server (frame source unavailable)
    modbus_port: int = 5020


class NotStarted(RuntimeError):
    """A change asked of the panel before its cycle runs (or of a part it does not have)."""


class EventBall(NamedTuple):
    """The event camera's ball as the MN's mirror of its PRes has it."""

    px: float  # event camera pixels (column, row)
    py: float
    x_mm: float  # table frame (the panel's calibration)
    y_mm: float
    valid: bool  # BallValid_U8 (True when the layout has no such object)
    stamp_ns: int


def build_od(peers: Mapping[str, Peer], cfg: PanelConfig, cycle_us: int) -> ObjectDictionary:
    """node_profile("mn") + the CNs' mirror objects + the panel's 0x2000.. objects, mapped."""
    entries = mirror_entries(peers) + panel_entries(cfg.geometry, source=cfg.source,
                                                    path=cfg.path, speed=cfg.speed,
                                                    light=cfg.light, motion=cfg.motion)
    od = node_profile("mn").extended(entries).object_dictionary()
    od.set(0x1006, 0, cycle_us)
    configure_mirrors(od, peers)
    return od


class PanelApp:
    """Owns the loop and the Modbus server (module doc)."""

    def __init__(self, cfg: PanelConfig, nodes: tuple[int, ...]) -> None:
        self.cfg = cfg
        self.peers = load_peers(nodes)
        if "cn_drive" not in self.peers:
            raise ValueError("the panel needs the drive (node 2) in its CN list")
        self.kin = Kinematics(cfg.geometry)
        self.latency = LatencyRecorder()
        self.server: Any = None
        self.loop: PanelLoop | None = None
        self.mn: ManagingNode | None = None
        self.device: MnDevice | None = None
        self._status: StatusWriter | None = None
        #: LDSI_Preset_U8 as the camera CN last confirmed it (None: not set from here)
        self.ldsi_preset: int | None = None
        cam = self.peers.get("cn_camera")
        self._preset_key = cam.cn_key("LDSI_Preset_U8") if cam is not None else None
        self._cam_counters = ({role: cam.mirror_key(name) for role, name in (
            ("events_in", "EventsIn_U32"), ("events_out", "EventsOut_U32"))}
            if cam is not None else {})

    def build_od(self, cycle_us: int) -> ObjectDictionary:
        return build_od(self.peers, self.cfg, cycle_us)

    def start_modbus(self) -> None:
        """The panel's Modbus/TCP server for the vision PC (none without a host)."""
        if self.cfg.modbus_host is None:
            return
        from appliances.mn_panel.modbus_server import VisionModbusServer

        self.server = VisionModbusServer(self.cfg.modbus_host, self.cfg.modbus_port).start()

    def attach(self, device: MnDevice) -> None:
        """Attach the panel to the MN device: the control loop as its process-data step."""
        mn = device.mn
        self.mn, self.device = mn, device
        cam = self.peers.get("cn_camera")
        cam_view = mn.cns.get(cam.node_id) if cam else None
        drive_view = mn.cns[self.peers["cn_drive"].node_id]
        self.loop = PanelLoop(
            device.od, self.peers, self.kin,
            frame_source=self.server.latest_position if self.server is not None else None,
            event_arrival_ns=(lambda: cam_view.rpdo_t_ns) if cam_view is not None else None,
            latency=self.latency, preq_sent_ns=lambda: drive_view.preq_t_ns)
        # the camera's PRes -> the drive's PReq within one cycle
        device.attach(MnAppHooks(on_process_data=self.loop.step,
                                 process_after=cam.node_id if cam is not None else None))

    def start_status(self, status_file: str | None) -> None:
        self._status = StatusWriter(app_status_path(status_file), self.snapshot,
                                    final=lambda: self.snapshot(final=True),
                                    save_samples=self.latency.save)
        self._status.start()

    def stop(self) -> None:
        if self._status:
            self._status.stop()
        if self.server is not None:
            self.server.stop()

    def snapshot(self, final: bool = False) -> dict:
        """The app status (side thread): loop figures, latency, Modbus; OD status updated.
        ``final``: the run's last status, with latency over the whole run."""
        out: dict[str, Any] = {"node": 240, "role": "mn_panel"}
        if self.loop is not None:
            snap = self.loop.snapshot(final)
            out["loop"] = snap
            lat = snap["latency"]["sensor_to_preq_us"]
            values = self.loop.values
            for name, k in (("LatencyP50_U32", "p50"), ("LatencyP99_U32", "p99"),
                            ("LatencyMax_U32", "max")):
                values[status_key(name)] = min(int(lat[k]), 0xFFFF_FFFF)
        if self.server is not None:
            st = self.server.stats
            out["modbus"] = {"host": self.server.host, "port": self.server.port,
                             "updates": st.updates, "clients": st.clients,
                             "requests": st.requests, "exceptions": dict(st.exceptions),
                             "stale": self.server.stale}
        return out

    # -- what an operator interface may show (any thread) ---------------------------------------
    @property
    def geometry(self) -> FiveBarGeometry:
        return self.cfg.geometry

    @property
    def started(self) -> bool:
        """The panel is attached to its MN (the cycle's values are there to show)."""
        return self.loop is not None and self.mn is not None

    def network(self) -> dict[str, Any] | None:
        """The MN and its CNs: NMT states and cycle counters (None before the start)."""
        mn = self.mn
        if mn is None:
            return None
        c = mn.counters
        return {"mn": {"state": mn.state.name, "cycles": c.cycles, "skipped": c.cycles_skipped,
                       "cycle_us": mn.cfg.cycle_us,
                       "soc_late_max_us": round(c.soc_late_ns_max / 1000, 1)},
                "cns": {str(n): {"state": cv.state.name, "boot": cv.boot.name,
                                 "pres_received": cv.pres_received,
                                 "pres_missed": cv.pres_missed, "lost": cv.lost_count}
                        for n, cv in mn.cns.items()}}

    def pres_latency_ns(self) -> dict[int, np.ndarray]:
        """Per CN, the MN's last PReq -> PRes times (ns)."""
        mn = self.mn
        return {} if mn is None else {n: r.values() for n, r in mn.pres_latency_ns.items()}

    def latency_ns(self) -> tuple[int, np.ndarray, np.ndarray]:
        """(samples, sensor -> PReq, arrival -> PReq) ns, as LatencyRecorder.arrays."""
        return self.latency.arrays()

    def command(self) -> dict[str, int]:
        """The command record 0x2000 (Panel_Command_REC), by member name."""
        v = self._values()
        return {n: v[cmd_key(n)] for n in COMMAND_NAMES}

    def status(self) -> dict[str, int]:
        """The status record 0x2002 (Panel_Status_REC), by member name."""
        v = self._values()
        return {n: v[status_key(n)] for n in STATUS_SUB}

    def loop_figures(self) -> dict[str, Any]:
        """The control loop's cycles and the text of its last error."""
        loop = self._loop()
        return {"cycles": loop.counters.cycles, "last_error_text": loop.last_error_text}

    def ball_event(self) -> EventBall | None:
        """The event camera's last ball position (None: no camera, or no position yet)."""
        loop = self.loop
        if loop is None or loop.cam is None:
            return None
        v, k = loop.values, loop.cam
        stamp = v[k["stamp"]]
        if not stamp:
            return None
        px, py = v[k["x"]] * loop.cam_scale, v[k["y"]] * loop.cam_scale
        x, y = loop.p2t(px, py)
        valid = bool(v[k["valid"]]) if k["valid"] is not None else True
        return EventBall(px, py, x, y, valid, stamp)

    def ball_frame(self) -> tuple[VisionFix, bool] | None:
        """The vision PC's last result even when stale, and whether it is (None: no server or
        no result yet)."""
        srv = self.server
        if srv is None or srv.last_fix is None:
            return None
        return srv.last_fix, srv.stale

    def arm_pose(self) -> tuple[tuple[float, float], tuple[float, float] | None] | None:
        """The drive's actual motor angles (rad) and the TCP they put the robot at (table mm;
        None where the arms meet in no pose, e.g. before the drive reported)."""
        loop = self.loop
        if loop is None:
            return None
        v, d = loop.values, loop.drv
        xi, sigma = from_units(v[d["pos1"]]), from_units(v[d["pos2"]])
        try:
            tcp: tuple[float, float] | None = self.kin.forward(xi, sigma)
        except ValueError:
            tcp = None
        return (xi, sigma), tcp

    def vision_parameters(self) -> dict[str, int] | None:
        """The vision PC's detector parameters (the Modbus registers; None: no server)."""
        return self.server.parameters() if self.server is not None else None

    def camera_counters(self) -> dict[str, Any] | None:
        """The camera's event counters from its PRes mirror, and the LDSI preset last set here
        (None: no camera CN)."""
        if "cn_camera" not in self.peers or self.loop is None:
            return None
        v = self.loop.values
        return {**{role: v[k] for role, k in self._cam_counters.items() if k is not None},
                "ldsi_preset": self.ldsi_preset}

    # -- the changes it may make (any thread but the cycle's) --------------------------------------
    def set_command(self, name: str, value: int) -> None:
        """Write one member of the command record 0x2000; the dictionary's limits refuse a bad
        value (SdoAbortError / ValueError / TypeError, as for an SDO write)."""
        self._loop().od.set(*cmd_key(name), value)

    def set_ldsi_preset(self, preset: int, timeout_s: float) -> None:
        """Write LDSI_Preset_U8 on the camera CN by SDO and wait for its answer (retried when a
        CN reboot cuts the transfer). SdoAbortError if the CN refuses it, TimeoutError."""
        device, cam = self.device, self.peers.get("cn_camera")
        if device is None:
            raise NotStarted("the panel has not started its cycle yet")
        if cam is None or cam.node_id not in device.mn.cns:
            raise NotStarted("no camera CN in this cell")
        index, sub = self._preset_key  # type: ignore[misc]
        for attempt in range(SDO_ATTEMPTS):
            try:
                device.sdo.write(cam.node_id, index, sub, bytes([preset])).result(timeout_s)
                break
            except SdoConnectionClosed:
                if attempt == SDO_ATTEMPTS - 1:
                    raise
                log.info("ldsi_preset: SDO connection closed (CN rebooted?), retrying")
        self.ldsi_preset = preset

    def set_vision_parameters(self, **raw: int) -> dict[str, int]:
        """Change detector parameters (the Modbus registers; ValueError as for a Modbus write)."""
        if self.server is None:
            raise NotStarted("the panel runs no Modbus server (no vision PC)")
        return self.server.set_parameters(**raw)

    def _loop(self) -> PanelLoop:
        if self.loop is None:
            raise NotStarted("the panel has not started its cycle yet")
        return self.loop

    def _values(self) -> dict:
        return self._loop().values
