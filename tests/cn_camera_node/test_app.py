"""The camera application on its dictionary, in memory: TPDO contents, validity, counters,
parameter writes (as the SDO server makes them) and their limits."""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from appliances.cn_camera import params as P
from appliances.cn_camera import process_data as pd
from appliances.cn_camera.ldsi import LDSI_LIMITS, Ldsi
from appliances.cn_camera.node import MAX_PENDING, CameraApp, warm_up
from appliances.cn_camera.presets import PRESETS
from appliances.cn_camera.hotpixel import HotPixelMask
from appliances.cn_camera.tracker import TRACKER_LIMITS, Tracker, TrackerParams
from epl.constants import SdoAbortCode as A
from epl.od import DataType, encode_value
from epl.pdo import RxPdo, TxPdo
from appliances.common.cn_dictionary import cn_profile
from epl.profiles import node_profile
from epl.sdo.errors import SdoAbortError

from .helpers import ball, samples, scene


@pytest.fixture(scope="module", autouse=True)
def _compiled() -> None:
    warm_up()


@pytest.fixture(scope="module")
def stream():
    data = scene(duration_s=1.0, seed=3)
    return data, samples(data.events)


class Clock:
    def __init__(self, t_ns: int = 0) -> None:
        self.t = t_ns

    def __call__(self) -> int:
        return self.t


def make_app(t_ns: int = 0) -> tuple[CameraApp, Clock]:
    clock = Clock(t_ns)
    return CameraApp(pd.object_dictionary(), clock_ns=clock), clock


def sdo_write(od, index: int, sub: int, value: int) -> None:
    """A write as the SDO server makes it: bytes of the entry's type, access checked."""
    od.write_bytes(index, sub, encode_value(od.variable(index, sub).data_type, value))


def reference(msgs, params=PRESETS["medium"]):
    """LDSI + tracker run independently over the same samples: (last position, in, out)."""
    f, tr, hot = Ldsi(params), Tracker(params=TrackerParams()), HotPixelMask(128, 128)
    last, n_in, n_out = None, 0, 0
    for m in msgs:
        ev = m["events"]
        out = f.process(hot(ev))
        n_in, n_out = n_in + len(ev), n_out + len(out)
        pos = tr.positions(out)
        if len(pos):
            last = pos[-1]
    return last, n_in, n_out


def test_tpdo_carries_the_trackers_position(stream) -> None:
    data, msgs = stream
    app, clock = make_app()
    for m in msgs:
        app.on_message(m)
        clock.t = int(m.t_data_ns)
    clock.t = int(data.events["t"][-1]) * 1000
    assert app.step() and app.counters.batches == len(msgs)
    assert not app.step()  # nothing new: the PRes need not be re-packed
    last, n_in, n_out = reference(msgs)
    x, y, stamp, valid = ball(app.od)
    assert (x, y, stamp, valid) == (round(float(last["cx"]) * 16) / 16,
                                    round(float(last["cy"]) * 16) / 16, int(last["t"]) * 1000, 1)
    # and it is where the ball is (the tracker returns an edge pixel: within the radius + 2)
    truth = data.centre_at(np.array([stamp // 1000]))[0]
    assert np.hypot(x - truth[0], y - truth[1]) < 5.0 + 2.0
    # the PRes payload the CN sends decodes on the MN's side to the same values
    mn = node_profile("mn").extended(pd.LAYOUT.mn_entries(pd.MN_BASE)).object_dictionary()
    pd.LAYOUT.configure_mn(mn, 0, pd.MN_BASE)
    payload = TxPdo(app.od, 0).pack()
    assert len(payload) == 25
    assert RxPdo(mn, 0).unpack_from(payload)
    got = [mn.get(*pd.LAYOUT.mn_key(pd.MN_BASE, v)) for v in pd.LAYOUT.tpdo]
    assert got == [stamp, x * 16, y * 16, n_in, n_out, 1]


def test_position_follows_the_ball_batch_by_batch(stream) -> None:
    data, msgs = stream
    app, clock = make_app()
    errors = []
    for m in msgs:
        app.on_message(m)
        clock.t = int(m.t_data_ns)
        app.step()
        x, y, stamp, valid = ball(app.od)
        if valid:
            c = data.centre_at(np.array([stamp // 1000]))[0]
            errors.append(np.hypot(x - c[0], y - c[1]))
    assert len(errors) > 0.8 * len(msgs)
    assert np.median(errors) < 6.0  # the ball radius (5 px) plus a pixel


def test_valid_flag_off_without_events_and_when_stale(stream) -> None:
    data, msgs = stream
    app, clock = make_app(t_ns=msgs[0].t_data_ns)
    app.step()
    assert ball(app.od) == (0, 0, 0, 0)
    for m in msgs[:200]:
        app.on_message(m)
    clock.t = int(msgs[199].t_data_ns)
    app.step()
    assert ball(app.od)[3] == 1
    stamp = ball(app.od)[2]
    clock.t = stamp + P.VALID_TIMEOUT_US * 1000  # exactly at the limit: still valid
    app.step()
    assert ball(app.od)[3] == 1
    clock.t += 1
    app.step()
    assert ball(app.od)[3] == 0 and ball(app.od)[2] == stamp  # position kept, marked stale


def test_counters_and_disable(stream) -> None:
    data, msgs = stream
    app, clock = make_app()
    v = app.od.values
    k_in = (pd.EVENTS_IN.index, pd.EVENTS_IN.sub)
    k_out = (pd.EVENTS_OUT.index, pd.EVENTS_OUT.sub)
    for m in msgs[:300]:
        app.on_message(m)
    app.step()
    _, n_in, n_out = reference(msgs[:300])
    assert (v[k_in], v[k_out]) == (n_in, n_out) and n_out > 0
    # the MN clears Enable_U8: events still counted in, none filtered, position invalid
    v[pd.ENABLE.index, pd.ENABLE.sub] = 0
    for m in msgs[300:400]:
        app.on_message(m)
    clock.t = int(msgs[399].t_data_ns)
    app.step()
    assert v[k_in] == n_in + sum(len(m["events"]) for m in msgs[300:400])
    assert v[k_out] == n_out
    assert ball(app.od)[3] == 0
    # the counters wrap as UNSIGNED32
    app.counters.events_in = (1 << 32) - 3
    app.on_message(msgs[400])
    app.step()
    assert v[k_in] == len(msgs[400]["events"]) - 3
    assert app.od.read_bytes(*k_in) == encode_value(DataType.UNSIGNED32, v[k_in])


def test_reset_request_is_a_change_of_value(stream) -> None:
    data, msgs = stream
    app, clock = make_app()
    for m in msgs[:300]:
        app.on_message(m)
    clock.t = int(msgs[299].t_data_ns)
    app.step()
    assert ball(app.od)[3] == 1 and app.ldsi.potentials()[0].any()
    key = (pd.RESET.index, pd.RESET.sub)
    app.od.values[key] = 1  # as the RPDO copy writes it
    app.step()
    assert ball(app.od) == (0, 0, 0, 0) and not app.ldsi.potentials()[0].any()
    assert app.counters.resets == 1
    app.step()  # the value stays 1: no second reset
    app.od.values[key] = 0
    app.step()
    assert app.counters.resets == 2


def test_parameters_are_od_objects_with_the_filters_limits() -> None:
    od = pd.object_dictionary()
    for name, index in P.LDSI_INDEX.items():
        v = od.variable(index, 0)
        assert (v.low, v.high) == (LDSI_LIMITS[name].min, LDSI_LIMITS[name].max)
        assert od.get(index) == getattr(PRESETS["medium"], name)
    for name, index in P.TRACKER_INDEX.items():
        v = od.variable(index, 0)
        assert (v.low, v.high) == (TRACKER_LIMITS[name].min, TRACKER_LIMITS[name].max)
    assert od.get(P.PRESET_INDEX) == P.PRESET_NAMES.index("medium")
    # eplcell sdo/xdd see the camera's objects through the same profile; the stack's profile
    # registry stays the communication profile alone
    from eplcell.appliance_profiles import appliance_profile

    whole = appliance_profile(1)
    assert whole.entries == cn_profile(pd.LAYOUT).entries
    assert whole.object_dictionary().variable(0x2015, 0).name == "LDSI_TNE_U8"
    assert 0x2015 not in node_profile(1).object_dictionary()


def test_parameter_write_changes_the_next_batch(stream) -> None:
    data, msgs = stream
    app, _ = make_app()
    for m in msgs[:300]:
        app.on_message(m)
    app.step()
    sdo_write(app.od, P.LDSI_INDEX["TNE"], 0, 10)
    assert app.ldsi.params.TNE == 10
    sdo_write(app.od, P.TRACKER_INDEX["radius"], 0, 5)
    assert app.tracker.params.radius == 5
    for m in msgs[300:]:
        app.on_message(m)
    app.step()
    # reference: the same stream with TNE changed at the same sample
    f = Ldsi(PRESETS["medium"])
    n_out = sum(len(f.process(m["events"])) for m in msgs[:300])
    f.set_params(TNE=10)
    n_out += sum(len(f.process(m["events"])) for m in msgs[300:])
    assert app.counters.events_out == n_out


@pytest.mark.parametrize("number,name", list(enumerate(P.PRESET_NAMES)))
def test_preset_selector_sets_every_ldsi_parameter(number: int, name: str) -> None:
    app, _ = make_app()
    sdo_write(app.od, 0x2019, 0, 4)  # DL: something no preset has
    sdo_write(app.od, P.PRESET_INDEX, 0, number)
    assert app.ldsi.params == PRESETS[name]
    assert P.ldsi_params(app.od) == PRESETS[name]
    assert app.od.get(P.PRESET_INDEX) == number


@pytest.mark.parametrize("index,value,code", [
    (P.LDSI_INDEX["TNE"], 11, A.VALUE_TOO_HIGH),
    (P.LDSI_INDEX["MTR"], 0, A.VALUE_TOO_LOW),
    (P.LDSI_INDEX["MTR"], 60_000_001, A.VALUE_TOO_HIGH),
    (P.PRESET_INDEX, 3, A.VALUE_TOO_HIGH),
    (P.TRACKER_INDEX["window"], 1, A.VALUE_TOO_LOW),
    (P.TRACKER_INDEX["radius"], 16, A.VALUE_TOO_HIGH),
])
def test_out_of_range_is_an_abort_and_changes_nothing(index: int, value: int, code: A) -> None:
    app, _ = make_app()
    before = (app.ldsi.params, app.tracker.params, dict(app.od.values))
    with pytest.raises(SdoAbortError) as exc:
        sdo_write(app.od, index, 0, value)
    assert exc.value.code == code
    assert (app.ldsi.params, app.tracker.params, dict(app.od.values)) == before


def test_status_objects_are_read_only() -> None:
    app, _ = make_app()
    with pytest.raises(SdoAbortError) as exc:
        sdo_write(app.od, P.STATUS_INDEX, 2, 5)
    assert exc.value.code == A.READ_ONLY
    with pytest.raises(SdoAbortError) as exc:
        sdo_write(app.od, pd.BALL_X.index, pd.BALL_X.sub, 5)
    assert exc.value.code == A.READ_ONLY


def test_inbox_overflow_is_counted_not_blocking(stream) -> None:
    _, msgs = stream
    app, _ = make_app()
    for i in range(MAX_PENDING + 7):
        app.on_message(msgs[i % len(msgs)])
    assert app.pending == MAX_PENDING and app.counters.overflow == 7
    app.step()
    assert app.od.get(P.STATUS_INDEX, 6) == 7 and app.pending == 0


def test_the_xdd_lists_the_camera_objects_with_their_limits() -> None:
    from epl.xdd import profile_xdd, read_object_list

    objs = read_object_list(profile_xdd(cn_profile(pd.LAYOUT)))
    tne = objs[(P.LDSI_INDEX["TNE"], 0)]
    assert (tne.name, tne.low, tne.high, tne.default) == ("LDSI_TNE_U8", 0, 10,
                                                          PRESETS["medium"].TNE)
    assert objs[(pd.BALL_INDEX, pd.BALL_X.sub)].data_type is DataType.INTEGER32
    assert objs[(pd.BALL_INDEX, pd.STAMP.sub)].pdo_mapping not in (None, "no")
    assert objs[(P.STATUS_INDEX, 2)].access == "ro"


def test_work_waits_between_soc_and_our_preq_only() -> None:
    """The camera works when the CN's rule lets it: not between a SoC and our PReq (PRes
    first), at the latest half a cycle after the SoC, always outside the cyclic states."""
    from appliances.cn_camera.node import CyclePhase
    from epl import frames as fr
    from epl.constants import NMTState as S
    from epl.dll.cn import CnConfig, ControlledNode
    from epl.transport.memory import MemoryHub

    with MemoryHub() as hub:
        mn, cn = hub.attach(240), ControlledNode(hub.attach(1), CnConfig(1, cycle_us=100_000))
        phase = CyclePhase(cn)
        assert phase.may_work() and not phase.pres_left  # nothing happened yet
        soc = fr.encode(fr.SoC(net_time=1, relative_time=1))
        for _ in range(2):  # NOT_ACTIVE -> PRE_OPERATIONAL_1 -> PRE_OPERATIONAL_2
            mn.send(soc, fr.BROADCAST)
            cn.poll(0.5)
        assert cn.state == S.PRE_OPERATIONAL_2
        assert not phase.may_work()  # a SoC came, our PReq is due: PRes first
        mn.send(fr.encode(fr.PReq(dst=1)), 1)
        cn.poll(0.5)
        assert phase.may_work() and phase.pres_left  # PRes left: the rest is the application's
        cn.set_cycle(2000)
        mn.send(soc, fr.BROADCAST)
        cn.poll(0.5)
        assert not phase.may_work()
        time.sleep(0.002)  # a PReq that never comes: after half a cycle, work anyway
        assert phase.may_work()


def test_algorithm_cost_and_latency_parts_are_measured(stream) -> None:
    data, msgs = stream
    app, clock = make_app()
    for m in msgs[:300]:
        m = dataclasses.replace(m, t_sent_ns=m.t_data_ns)  # sent as its tick ended
        clock.t = int(m.t_sent_ns) + 200_000  # the callback: 0.2 ms after the plant sent it
        app.on_message(m)
        clock.t += 100_000  # the node gets to it 0.1 ms later
        app.step()
        clock.t += 300_000  # and its PReq comes 0.3 ms after that
        app.pres_sent()
    c = app.counters
    assert 0 < c.delivered <= c.positions and c.algo_cpu_ns > 0
    a = app.snapshot()["algorithm"]
    assert a["positions_delivered"] == c.delivered
    assert a["cpu_us_per_position"] == pytest.approx(c.algo_cpu_ns / 1000 / c.delivered)
    assert sum(a["stage_share"].values()) == pytest.approx(1.0)
    parts = app.latency_parts_us()
    assert parts["bus"]["p50"] == pytest.approx(200.0)
    assert parts["camera"]["p50"] == pytest.approx(100.0)
    assert parts["wait_for_preq"]["p50"] == pytest.approx(300.0)
    # the stamp is an event of the batch: before the plant sent it, by under a batch and a bit
    assert 0 <= parts["plant_batching"]["p50"] < 2000
    assert parts["bus"]["n"] == c.delivered
    app.pres_sent()  # no new position since: nothing more is recorded
    assert app.latency_parts_us()["bus"]["n"] == c.delivered


def test_ring_stats_cover_the_newest_samples_after_the_ring_wraps() -> None:
    from epl.dll.ring import SampleRing
    ring = SampleRing(8)
    for v in range(1000, 13000, 1000):  # 12 samples into 8 slots
        ring.append(v)
    assert ring.summary() == {"n": 8, "p50": 9.0, "p99": 12.0, "max": 12.0, "mean": 8.5}
    # the newest 3: 10, 11, 12 µs, wherever they sit in the ring, oldest first
    assert ring.newest(3).tolist() == [10_000, 11_000, 12_000]
    assert ring.summary(3) == {"n": 3, "p50": 11.0, "p99": 12.0, "max": 12.0, "mean": 11.0}
    assert SampleRing(8).summary()["n"] == 0
