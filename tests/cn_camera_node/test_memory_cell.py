"""The camera CN and an MN with the camera's mirror over the in-memory hub: PRes → MN objects,
PReq → enable, and parameters by a real SDO client ↔ server exchange while cycling."""
from __future__ import annotations

import itertools
import threading
import time

import numpy as np
import pytest

from appliances.cn_camera import params as P
from appliances.cn_camera import process_data as pd
from appliances.cn_camera.node import CameraApp, CameraNode, warm_up
from appliances.cn_camera.presets import PRESETS
from epl.device import CnDevice, MnDevice
from epl.clock import now_ns
from epl.dll.cn import CnConfig, ControlledNode
from epl.constants import NMTState as S
from epl.constants import SdoAbortCode as A
from epl.dll.mn import CnSpec, ManagingNode, MnConfig
from epl.runtime.process import identity_from_od
from epl.od import DataType, encode_value
from epl.profiles import node_profile
from epl.sdo.errors import SdoAbortError
from epl.transport.memory import MemoryHub

from appliances.common import bus

from .helpers import SCHEMA, samples, scene

CYCLE_US = 5000
DURATION_US = 3_000_000


def mn_value(od, var) -> int:
    return od.get(*pd.LAYOUT.mn_key(pd.MN_BASE, var))


def wait(cond, timeout_s: float = 10.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False


@pytest.fixture(scope="module")
def stream():
    """Made before the nodes start: the generator's numba kernel holds the GIL for a while."""
    warm_up()
    data = scene(duration_s=DURATION_US / 1e6, seed=5, t0_us=0)
    return data, [m["events"].copy() for m in samples(data.events)]


@pytest.fixture
def cell(stream):
    hub = MemoryHub()
    cn_od = pd.object_dictionary()
    cn_od.set(0x1006, 0, CYCLE_US)
    device = CnDevice(hub.attach(1), CnConfig(1, cycle_us=CYCLE_US,
                                              identity=identity_from_od(cn_od)), cn_od)
    cn = device.cn
    app = CameraApp(cn_od)
    device.attach(CameraNode(device, app).app_hooks())
    mn_od = node_profile("mn").extended(pd.LAYOUT.mn_entries(pd.MN_BASE)).object_dictionary()
    mn_od.set(0x1006, 0, CYCLE_US)
    pd.LAYOUT.configure_mn(mn_od, 0, pd.MN_BASE)  # channel 0: CN 1 in the MN's profile
    binding = MnDevice(hub.attach(240), [CnSpec(1, pres_timeout_us=3000)],
                       MnConfig(cycle_us=CYCLE_US, boot_listen_ms=5), mn_od)
    mn = binding.mn
    stop = threading.Event()

    def cn_loop() -> None:
        while not stop.is_set():
            cn.poll(0.005)
            device.step()

    threads = [threading.Thread(target=cn_loop, daemon=True),
               threading.Thread(target=mn.run, args=(stop.is_set,), daemon=True)]
    for t in threads:
        t.start()
    try:
        assert wait(lambda: cn.state == S.OPERATIONAL and mn.state == S.OPERATIONAL, 20)
        yield app, cn, mn, binding
    finally:
        stop.set()
        for t in threads:
            t.join(5)


def feed(app: CameraApp, batches, offset_us: int, stop: threading.Event) -> None:
    """The zenoh side: one sample per plant tick, on another thread, as zenoh does, with the
    events stamped from ``offset_us`` on (so they are fresh when the CN sees them); the
    stream repeats until stopped (repetition k shifted by k · DURATION_US)."""
    seq = 0
    for rep in itertools.count():
        for ev in batches:
            if stop.is_set():
                return
            ev = ev.copy()
            ev["t"] += offset_us + rep * DURATION_US
            app.on_message(bus.decode(SCHEMA, bus.encode(SCHEMA, [ev], seq=seq)))
            seq += 1
            time.sleep(0.001)


@pytest.mark.timeout(60)
def test_pres_reaches_the_mn_and_sdo_steers_the_filter(stream, cell) -> None:
    data, batches = stream
    app, cn, mn, binding = cell
    mn_od = binding.od
    offset_us = now_ns() // 1000
    stop = threading.Event()
    feeder = threading.Thread(target=feed, args=(app, batches, offset_us, stop), daemon=True)
    feeder.start()
    try:
        # PRes: the MN's mirror shows a valid position, the CN's own values one cycle later
        assert wait(lambda: mn_value(mn_od, pd.VALID) == 1)
        assert wait(lambda: mn_value(mn_od, pd.EVENTS_OUT) > 0)
        x = mn_value(mn_od, pd.BALL_X) / pd.BALL_SCALE
        y = mn_value(mn_od, pd.BALL_Y) / pd.BALL_SCALE
        stamp = mn_value(mn_od, pd.STAMP)
        c = data.centre_at(np.array([(stamp // 1000 - offset_us) % DURATION_US]))[0]
        assert np.hypot(x - c[0], y - c[1]) < 7.0
        assert mn_value(mn_od, pd.EVENTS_IN) >= mn_value(mn_od, pd.EVENTS_OUT) > 0

        # SDO: preset "high" through the MN's client and the CN's server, while cycling
        binding.sdo.write(1, P.PRESET_INDEX, 0, encode_value(DataType.UNSIGNED8, 2)).result(10)
        assert app.ldsi.params == PRESETS["high"]
        data_tne = binding.sdo.read(1, P.LDSI_INDEX["TNE"], 0).result(10)
        assert data_tne == bytes([PRESETS["high"].TNE])

        # out of range: the client gets the abort code, the CN keeps cycling
        fut = binding.sdo.write(1, P.LDSI_INDEX["TNE"], 0, encode_value(DataType.UNSIGNED8, 11))
        with pytest.raises(SdoAbortError) as exc:
            fut.result(10)
        assert exc.value.code == A.VALUE_TOO_HIGH
        fut = binding.sdo.write(1, P.LDSI_INDEX["MTR"], 0, encode_value(DataType.UNSIGNED32, 0))
        with pytest.raises(SdoAbortError) as exc:
            fut.result(10)
        assert exc.value.code == A.VALUE_TOO_LOW
        assert app.ldsi.params == PRESETS["high"]
        sent = cn.counters.pres_sent
        assert wait(lambda: cn.counters.pres_sent > sent + 5)
        assert cn.state == S.OPERATIONAL

        # PReq: the MN clears Enable_U8, the camera stops filtering and says so
        mn_od.set(*pd.LAYOUT.mn_key(pd.MN_BASE, pd.ENABLE), 0)
        assert wait(lambda: app.od.values[pd.ENABLE.index, pd.ENABLE.sub] == 0)
        # the RPDO copy and the filter share the CN's thread: no batch is filtered after this
        out, events_in = app.counters.events_out, app.counters.events_in
        assert wait(lambda: mn_value(mn_od, pd.EVENTS_IN) > events_in + 100)
        assert mn_value(mn_od, pd.EVENTS_OUT) == out
        assert mn_value(mn_od, pd.VALID) == 0
    finally:
        stop.set()
        feeder.join(5)
