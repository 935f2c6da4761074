"""The panel application assembled: the MN's dictionary, the control loop, the Modbus server,
the app status file. ``python -m appliances.mn_panel`` (``__main__``) is a thin CLI over this.

Threads: the MN's cycle (the control loop runs inside it, in on_process_data); the Modbus/TCP
server (its own thread and asyncio loop; the cycle only reads its latest result, one tuple);
the status writer (``mn_panel.app.json`` next to the status file, 4 times a second: statistics
and OD status figures are computed there, never in the cycle); the control socket (epl.runtime.control).
The panel needs no zenoh session: everything it exchanges goes over POWERLINK and Modbus/TCP
(the HMI reads the MN's dictionary through the control socket).
"""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from typing import Any, Mapping

from appliances.common.fivebar import FiveBarGeometry
from appliances.mn_panel.control import PanelLoop
from appliances.mn_panel.kinematics import Kinematics
from appliances.mn_panel.latency import LatencyRecorder, PreqStamper
from appliances.mn_panel.objects import Source, panel_entries, status_key
from appliances.mn_panel.peers import Peer, configure_mirrors, load_peers, mirror_entries
from epl.device import MnAppHooks, MnDevice
from epl.dll.mn import ManagingNode
from epl.runtime.status import StatusWriter
from epl.od import ObjectDictionary
from epl.profiles import node_profile
from epl.transport.base import Transport

log = logging.getLogger("mn_panel")


@dataclass(frozen=True)
class PanelConfig:
    source: Source = Source.EVENT
    path: int = 1  # 0 = valves off
    speed: int = 1  # 0 low, 1 medium, 2 high
    light: int = 1
    geometry: FiveBarGeometry = FiveBarGeometry()
    modbus_host: str | None = "127.0.0.1"  # None: no Modbus server (frame source unavailable)
    modbus_port: int = 5020


def build_od(peers: Mapping[str, Peer], cfg: PanelConfig, cycle_us: int) -> ObjectDictionary:
    """node_profile("mn") + the CNs' mirror objects + the panel's 0x2000.. objects, mapped."""
    entries = mirror_entries(peers) + panel_entries(cfg.geometry, source=cfg.source,
                                                    path=cfg.path, speed=cfg.speed,
                                                    light=cfg.light)
    od = node_profile("mn").extended(entries).object_dictionary()
    od.set(0x1006, 0, cycle_us)
    configure_mirrors(od, peers)
    return od


class PanelApp:
    """Owns the loop and the Modbus server; ``setup`` is run_mn's setup hook."""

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
        self._status: StatusWriter | None = None
        self.binding: MnDevice | None = None
        self.hmi: Any = None  # HMI (issue 9): appliances.mn_panel.hmi.server.HmiServer

    def build_od(self, cycle_us: int) -> ObjectDictionary:
        return build_od(self.peers, self.cfg, cycle_us)

    def wrap_transport(self, t: Transport) -> Transport:
        """The MN's transport with the PReq stamp for the latency figures."""
        return PreqStamper(t, self.peers["cn_drive"].node_id, self.latency)  # type: ignore

    def start_modbus(self) -> None:
        """INTEGRATION POINT (vision branch, merged): the panel's Modbus/TCP server."""
        if self.cfg.modbus_host is None:
            return
        from appliances.mn_panel.modbus_server import VisionModbusServer

        self.server = VisionModbusServer(self.cfg.modbus_host, self.cfg.modbus_port).start()

    def attach(self, device: MnDevice) -> None:
        """Attach the panel to the MN device: the control loop as its process-data step."""
        binding = device
        mn = device.mn
        self.mn = mn
        self.binding = binding  # HMI (issue 9): its SDO client sets the camera's LDSI preset
        cam = self.peers.get("cn_camera")
        cam_view = mn.cns.get(cam.node_id) if cam else None
        self.loop = PanelLoop(
            binding.od, self.peers, self.kin,
            frame_source=self.server.latest_position if self.server is not None else None,
            event_arrival_ns=(lambda: cam_view.rpdo_t_ns) if cam_view is not None else None,
            latency=self.latency)
        # the camera's PRes -> the drive's PReq within one cycle
        device.attach(MnAppHooks(on_process_data=self.loop.step,
                                 process_after=cam.node_id if cam is not None else None))

    # --- HMI (issue 9) ------------------------------------------------------------------------
    def start_hmi(self, host: str | None, port: int, token_file: str | None,
                  unix_path: str | None = None) -> None:
        """The HMI's HTTP server in its own thread; a port in use is logged, never fatal (the
        cell runs on without its HMI)."""
        from appliances.mn_panel.hmi.server import HmiServer, load_or_create_token

        token = load_or_create_token(token_file) if token_file else None
        try:
            self.hmi = HmiServer(self, host, port, token, unix_path).start()
        except OSError as exc:
            log.warning("HMI not started on %s:%d%s: %s", host, port,
                        f" / {unix_path}" if unix_path else "", exc)
            return
        log.info("HMI on %s (%s)", self.hmi.url,
                 "changes need the token in " + token_file if token_file
                 else "view only: no --hmi-token-file")

    def start_status(self, status_file: str | None) -> None:
        path = None
        if status_file:
            base = status_file[:-len(".status.json")] if status_file.endswith(".status.json") \
                else os.path.splitext(status_file)[0]
            path = base + ".app.json"
        self._status = StatusWriter(path, self.snapshot)
        self._status.start()

    def stop(self) -> None:
        if self._status:
            self._status.stop()
        if self.hmi is not None:  # HMI (issue 9)
            self.hmi.stop()
        if self.server is not None:
            self.server.stop()

    def snapshot(self) -> dict:
        """The app status (side thread): loop figures, latency, Modbus; OD status updated."""
        out: dict[str, Any] = {"node": 240, "role": "mn_panel"}
        if self.loop is not None:
            snap = self.loop.snapshot()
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
