"""An MN and three CNs, each a device with its OD and SDO, on the in-memory hub, each in its
own thread: the boot-up under the hub's fault injection (tests/conformance/test_boot.py)."""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

from epl.boot import BootTimes
from epl.constants import NMTState as S
from epl.device import CnDevice, MnDevice
from epl.dll.cn import CnConfig
from epl.dll.mn import MnConfig
from epl.profiles import node_profile
from epl.runtime.process import cn_specs_from_od, identity_from_od
from epl.transport.memory import MemoryHub

CYCLE_US = 5000
NAMES = {1: "camera", 2: "drive", 3: "io"}
#: short 0x1F89 times, so a test sees several attempts within seconds
TIMES = BootTimes(timeout_preop2_us=1_500_000, timeout_ready_to_op_us=1_000_000,
                  identification_timeout_us=500_000, configuration_timeout_us=1_500_000,
                  start_cn_timeout_us=1_000_000)


@dataclass
class BootCell:
    hub: MemoryHub = field(default_factory=MemoryHub)
    times: BootTimes = TIMES
    stop: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        self.cns: dict[int, CnDevice] = {}
        for n, name in NAMES.items():
            od = node_profile(name).object_dictionary()
            od.set(0x1006, 0, CYCLE_US)
            cfg = CnConfig(n, cycle_us=CYCLE_US, identity=identity_from_od(od))
            self.cns[n] = CnDevice(self.hub.attach(n), cfg, od)
        od = node_profile("mn").object_dictionary()
        od.set(0x1006, 0, CYCLE_US)
        for n in NAMES:
            od.set(0x1F92, n, 3_000_000)
        specs = cn_specs_from_od(od, tuple(NAMES))
        self.mn = MnDevice(self.hub.attach(240), specs,
                           MnConfig(cycle_us=CYCLE_US, boot_listen_ms=5, boot_times=self.times),
                           od)
        self.threads = [threading.Thread(target=self._cn_loop, args=(d,), daemon=True)
                        for d in self.cns.values()]
        self.threads.append(threading.Thread(target=self.mn.mn.run, args=(self.stop.is_set,),
                                             daemon=True))

    def _cn_loop(self, dev: CnDevice) -> None:
        while not self.stop.is_set():
            dev.cn.poll(0.005)
            dev.step()

    def __enter__(self) -> "BootCell":
        for t in self.threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(5)
        self.hub.close()

    def all_operational(self) -> bool:
        mn = self.mn.mn
        return mn.state == S.OPERATIONAL and all(
            d.cn.state == S.OPERATIONAL and mn.cns[n].state == S.OPERATIONAL
            and mn.boot.cn[n].step.name == "OPERATIONAL" for n, d in self.cns.items())

    def wait_operational(self, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.all_operational():
                return True
            time.sleep(0.02)
        return False

    def describe(self) -> str:
        mn = self.mn.mn
        return (f"MN {mn.state.name}; " + "; ".join(
            f"CN {n}: {d.cn.state.name}, MN sees {mn.cns[n].state.name} step "
            f"{mn.boot.cn[n].step.name} attempt {mn.boot.cn[n].attempt} timeouts "
            f"{mn.boot.cn[n].timeouts}" for n, d in self.cns.items()))
