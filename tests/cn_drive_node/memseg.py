"""An in-memory segment: MN (MnDevice + Panel) and the drive and/or I/O CN with their real
bindings and applications, each node loop on its own thread (epl.transport.memory.MemoryHub)."""
from __future__ import annotations

import threading
import time
from collections.abc import Callable

from appliances.cn_drive import process_data as dpd
from appliances.cn_drive.node import DriveNode, StoWire
from appliances.cn_io import process_data as ipd
from appliances.cn_io.node import IoNode
from epl.device import CnDevice, MnAppHooks, MnDevice
from epl.dll.cn import CnConfig, ControlledNode
from epl.constants import NMTState
from epl.dll.mn import CnSpec, MnConfig
from epl.transport.memory import MemoryHub
from tests.cn_drive_node.harness import Panel, mn_dictionary

COMMAND_TIMEOUT_CYCLES = 5
CYCLE_US = 4000  # threads of one process share the GIL: a relaxed cycle keeps the test honest


class MemorySegment:
    def __init__(self, drive: bool = True, io: bool = True, cycle_us: int = CYCLE_US,
                 hub: MemoryHub | None = None) -> None:
        self.hub = hub or MemoryHub()
        self.cycle_us = cycle_us
        self.stop = threading.Event()
        self.threads: list[threading.Thread] = []
        self.cns: dict[int, ControlledNode] = {}
        self.wire = StoWire()
        self.angles: list[tuple[int, float, float, int]] = []
        self.wire_log: list[tuple[int, bool, int, int]] = []
        self.outputs_log: list[tuple[int, int, bool]] = []
        self.drive: DriveNode | None = None
        self.io: IoNode | None = None
        nodes = []
        if drive:
            device = self._cn(dpd)
            self.drive = DriveNode(device, wire=self.wire,
                                   publish_angles=lambda *a: self.angles.append(a))
            device.attach(self.drive.app_hooks())
            self._loop(device.cn, self.drive.idle)
            nodes.append(dpd.NODE_ID)
        if io:
            device = self._cn(ipd)
            self.io = IoNode(device, wire=self._on_wire,
                             publish_outputs=lambda *a: self.outputs_log.append(a))
            device.attach(self.io.app_hooks())
            self._loop(device.cn, self.io.idle)
            nodes.append(ipd.NODE_ID)
        self.mn_od = mn_dictionary(drive, io)
        self.mn_od.set(0x1006, 0, cycle_us)  # the MN writes it to each CN at boot
        self.panel = Panel(self.mn_od, drive=drive, io=io)
        self.binding = MnDevice(self.hub.attach(240),
                                [CnSpec(n, pres_timeout_us=cycle_us // 2) for n in nodes],
                                MnConfig(cycle_us=cycle_us, boot_listen_ms=5), self.mn_od,
                                MnAppHooks(on_process_data=self.panel.on_cycle))
        self.mn = self.binding.mn
        self.threads.append(threading.Thread(target=self.mn.run, args=(self.stop.is_set,),
                                             daemon=True))

    def _on_wire(self, t: int, closed: bool, state: int, inputs: int) -> None:
        self.wire_log.append((t, closed, state, inputs))
        self.wire.feed(closed, t)  # the wire to the drive, without zenoh

    def _cn(self, process_data) -> CnDevice:
        layout = process_data.LAYOUT
        od = process_data.object_dictionary()
        if layout is dpd.LAYOUT:
            # 5 (not 3) missed cycles: threads sharing one GIL on a shared host skip cycles
            od.set(dpd.PARAMS, 1, COMMAND_TIMEOUT_CYCLES)
        elif layout is ipd.LAYOUT:
            od.set(ipd.PARAMS, 1, 1000)  # comm timeout 1 s: a stalled host must not restart paths
        od.set(0x1006, 0, self.cycle_us)
        device = CnDevice(self.hub.attach(layout.node_id),
                          CnConfig(layout.node_id, cycle_us=self.cycle_us), od)
        self.cns[layout.node_id] = device.cn
        return device

    def _loop(self, cn: ControlledNode, idle: Callable) -> None:
        def run() -> None:
            while not self.stop.is_set():
                cn.poll(0.005)
                idle(cn)
        self.threads.append(threading.Thread(target=run, daemon=True))

    def __enter__(self) -> "MemorySegment":
        for t in self.threads:
            t.start()
        if self.io is not None:
            self.io.chain.start()  # the relay's heartbeat (staleness, wire)
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        if self.io is not None:
            self.io.chain.stop()
        for t in self.threads:
            t.join(5)

    def wait(self, cond: Callable[[], bool], timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return
            time.sleep(0.005)
        raise AssertionError(f"not within {timeout} s: {what}")

    def operational(self) -> bool:
        return all(cn.state == NMTState.OPERATIONAL for cn in self.cns.values())
