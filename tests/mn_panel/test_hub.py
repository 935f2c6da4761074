"""The panel as the MN over a MemoryHub with the REAL drive and I/O CN applications
(appliances.cn_drive.node.DriveNode, appliances.cn_io.node.IoNode on their own bindings), each
node loop on its own thread; the STO wire runs from the I/O node's safety chain to the drive,
as cn_io/cn_drive wire it (without zenoh).

The chain: buttons released but the relay open after power-up (manual start) -> the drive sees
STO and cannot leave SWITCH_ON_DISABLED -> the HMI's reset acknowledgement (0x2000/9) is
forwarded to cn_io as a pulse -> relay RUN -> STO off -> the panel's enable sequence
(Shutdown, Switch on, Enable operation), homing, and a manual target followed with the stamp.
"""
from __future__ import annotations

import threading
import time

import pytest

from appliances.cn_drive import process_data as dpd
from appliances.common.cia402 import State
from appliances.cn_drive.process_data import UNITS_PER_RAD
from appliances.cn_drive.node import DriveNode, StoWire
from appliances.cn_io.node import IoNode
from appliances.cn_io.process_data import RelayState
from appliances.mn_panel.app import PanelApp, PanelConfig
from appliances.mn_panel.objects import Source, cmd_key, status_key
from epl.device import CnDevice, MnDevice
from epl.clock import now_ns
from epl.dll.cn import CnConfig, ControlledNode
from epl.dll.mn import MnConfig
from epl.runtime.process import cn_specs_from_od, identity_from_od
from epl.transport.memory import MemoryHub
from tests.helpers import wait_for

CYCLE_US = 4000  # in-process threads share the GIL: a relaxed cycle (as tests/cn_drive_node)


class Segment:
    def __init__(self) -> None:
        self.hub = MemoryHub()
        self.stop = threading.Event()
        self.threads: list[threading.Thread] = []
        self.app = PanelApp(PanelConfig(source=Source.HOME, modbus_host=None), (2, 3))
        self.od = self.app.build_od(CYCLE_US)
        for n in (2, 3):
            self.od.set(0x1F92, n, CYCLE_US * 500)  # PRes timeout: half a cycle, ns
        self.wire = StoWire()
        drive = self._cn("cn_drive")
        drive.od.set(dpd.PARAMS, 1, 5)  # 5 missed cycles before the quick stop (shared GIL)
        drive.od.set(dpd.PARAMS, 2, 250)  # STO wire timeout 250 ms: heartbeat threads, one GIL
        self.drive = DriveNode(drive, wire=self.wire)
        drive.attach(self.drive.app_hooks())
        io = self._cn("cn_io")
        self.io = IoNode(io, wire=lambda t, closed, state, inputs: self.wire.feed(closed, t))
        io.attach(self.io.app_hooks())
        self._loop(drive.cn, self.drive.idle)
        self._loop(io.cn, self.io.idle)
        self.t = self.app.wrap_transport(self.hub.attach(240))
        device = MnDevice(self.t, cn_specs_from_od(self.od, (2, 3)),
                          MnConfig(cycle_us=CYCLE_US, boot_listen_ms=5), self.od)
        self.app.attach(device)
        self.mn = device.mn
        self.threads.append(threading.Thread(target=self.mn.run, args=(self.stop.is_set,),
                                             daemon=True))
        # the plant's button sampler: both E-stops released, reset button not pressed
        self.threads.append(threading.Thread(target=self._buttons, daemon=True))

    def _cn(self, name: str) -> CnDevice:
        peer = self.app.peers[name]
        od = peer.dictionary()
        od.set(0x1006, 0, CYCLE_US)
        device = CnDevice(self.hub.attach(peer.node_id), CnConfig(
            peer.node_id, cycle_us=CYCLE_US, identity=identity_from_od(od)), od)
        return device

    def _loop(self, cn: ControlledNode, idle) -> None:
        def run() -> None:
            while not self.stop.is_set():
                cn.poll(0.005)
                idle(cn)
        self.threads.append(threading.Thread(target=run, daemon=True))

    def _buttons(self) -> None:
        while not self.stop.wait(0.05):
            self.io.chain.feed_buttons(False, False, False, now_ns())

    def __enter__(self) -> "Segment":
        for th in self.threads:
            th.start()
        self.io.chain.start()  # the relay's heartbeat on the STO wire
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.io.chain.stop()
        for th in self.threads:
            th.join(5)
        self.t.close()


@pytest.mark.timeout(60)
def test_reset_ack_then_enable_sequence_homing_and_a_target_with_the_real_cns() -> None:
    with Segment() as seg:
        app, od, loop = seg.app, seg.od, seg.app.loop
        drive = seg.drive.drive
        wait_for(lambda: seg.mn.state.name == "OPERATIONAL", 20, "the MN OPERATIONAL")
        wait_for(lambda: od.get(*status_key("SafetyState_U8")) == RelayState.AWAIT_RESET, 10,
                 "the relay waiting for its reset (manual start), shown on the panel")
        time.sleep(0.2)
        assert all(a.state is State.SWITCH_ON_DISABLED for a in drive.axes)  # STO holds it
        assert not any(a.ready for a in loop.axes)
        # the operator acknowledges on the HMI (as `eplcell sdo write 240 0x2000 9 1`)
        od.write_bytes(*cmd_key("ResetAck_U8"), b"\x01")
        wait_for(lambda: od.get(*status_key("SafetyState_U8")) == RelayState.RUN, 10,
                 "the relay closed by the forwarded reset acknowledgement")
        wait_for(lambda: all(a.ready for a in loop.axes), 20, "both axes enabled and homed")
        for i, ax in enumerate(drive.axes):
            ts = [e.transition for e in drive.events if e.axis == i and e.transition]
            assert ts[-3:] == [2, 3, 4], ts  # Shutdown, Switch on, Enable operation
            assert ax.homed and ax.state is State.OPERATION_ENABLED
        assert od.get(*status_key("DriveHomed_U8")) == 0b11
        # a manual target through the panel's objects
        od.write_bytes(*cmd_key("ManualX_I32"), (90_000).to_bytes(4, "little", signed=True))
        od.write_bytes(*cmd_key("ManualY_I32"), (220_000).to_bytes(4, "little", signed=True))
        od.set(*cmd_key("Source_U8"), int(Source.MANUAL))
        want = app.kin.inverse(90.0, 220.0)
        wait_for(lambda: all(abs(a.axis.p_act - w) < 1e-4 for a, w in zip(drive.axes, want)),
                 20, "the arms at the manual target")
        x, y = app.kin.forward(*(a.axis.p_act for a in drive.axes))
        assert (x, y) == pytest.approx((90.0, 220.0), abs=0.05)
        assert od.get(*status_key("TargetAxis1_I32")) == round(want[0] * UNITS_PER_RAD)
        # the stamp of the data used came back from the drive (SensorStampEcho_U64)
        echo = loop.values[app.peers["cn_drive"].layout.mn_key(
            app.peers["cn_drive"].mn_base, dpd.LAYOUT.var("SensorStampEcho_U64"))]
        wait_for(lambda: loop.values[app.peers["cn_drive"].layout.mn_key(
            app.peers["cn_drive"].mn_base, dpd.LAYOUT.var("SensorStampEcho_U64"))]
            == loop._good_stamp, 5, "the stamp echoed")
        assert echo in (0, loop._good_stamp) or echo < loop._good_stamp
