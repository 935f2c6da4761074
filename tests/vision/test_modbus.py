"""Modbus/TCP between the vision PC and the panel over real sockets on 127.0.0.1: the map, each
exception code, HMI parameters reaching the client, stale detection, several clients, reconnect."""
from __future__ import annotations

import math
import time
from pathlib import Path

import pytest
from pymodbus.client import ModbusTcpClient

from appliances.common import modbus_map as mm
from appliances.common.modbus_map import PANEL, PARAMS, RESULT, BlobStatus
from appliances.mn_panel.modbus_server import VisionModbusServer
from appliances.vision_pc.modbus_client import Backoff, PanelLink, result_registers
from appliances.vision_pc.pipeline import BlobResult, PipelineParams
from epl.clock import now_ns
from tests.helpers import eventually


def _ok(x=123.45, y=67.89, status=BlobStatus.OK) -> BlobResult:
    return BlobResult(status, x, y, 0.0, 0.0, 2000, 1, 1_500_000)


def _client(srv: VisionModbusServer) -> ModbusTcpClient:
    c = ModbusTcpClient("127.0.0.1", port=srv.port, timeout=2, retries=0)
    assert c.connect()
    return c


def test_map_codec_round_trip_and_docs_table() -> None:
    raw = RESULT.to_raw({"ball_x": -12.34, "ball_y": 299.99, "frame_counter": 70000,
                         "frame_ts": 1_765_000_000_123_456_789, "status": 1, "blob_count": 1,
                         "blob_area": 2400, "pipeline_us": 1800})
    regs = RESULT.pack_raw(raw)
    assert len(regs) == RESULT.count == 14 and all(0 <= r <= 0xFFFF for r in regs)
    assert regs[0:2] == [0xFFFF, (-1234) & 0xFFFF]  # INT32, high word first
    back = RESULT.from_raw(RESULT.unpack_raw(regs))
    assert back["ball_x"] == pytest.approx(-12.34) and back["frame_ts"] == 1_765_000_000_123_456_789
    doc = Path(__file__).parents[2] / "docs" / "bench_vision.md"
    assert mm.markdown_table() in doc.read_text(), "docs/bench_vision.md register table is out of date"


def test_exchange_writes_result_and_reads_parameters(server: VisionModbusServer) -> None:
    link = PanelLink("127.0.0.1", server.port)
    try:
        assert server.latest_position() is None and server.stale
        ts = now_ns() - 5_000_000
        params = link.exchange(_ok(), 41, ts)
        assert params == PipelineParams(**server.parameters())  # first exchange: the panel's set
        fix = server.latest_position()
        assert fix is not None and fix.status is BlobStatus.OK and not server.stale
        assert fix.x_mm == pytest.approx(123.45) and fix.y_mm == pytest.approx(67.89)
        assert fix.frame_ts_ns == ts and fix.received_ns >= ts
        assert link.exchange(_ok(), 42, ts) is None  # unchanged parameters: nothing to apply
        # the HMI changes a parameter: the very next exchange returns it
        server.set_parameters(thresh_low=170, erode_iterations=2)
        p = link.exchange(_ok(), 43, ts)
        assert p is not None and p.thresh_low == 170 and p.erode_iterations == 2
        with pytest.raises(ValueError, match="thresh_low <= thresh_high"):
            server.set_parameters(thresh_low=250, thresh_high=200)
        # no blob: the panel gets the status and NaN, never the previous position
        link.exchange(BlobResult(BlobStatus.NO_BLOB, math.nan, math.nan, math.nan, math.nan, 0, 0, 1), 44, ts)
        fix = server.latest_position()
        assert fix.status is BlobStatus.NO_BLOB and math.isnan(fix.x_mm) and math.isnan(fix.y_mm)
        # nothing for longer than the stale time: no position, source marked stale
        time.sleep(0.3)
        assert server.latest_position() is None and server.stale
        assert server.stats.stale_transitions == 1 and server.stats.updates == 4
    finally:
        link.close()


def test_exception_codes(server: VisionModbusServer) -> None:
    c = _client(server)
    try:
        def code(rsp):
            assert rsp.isError(), rsp
            return rsp.exception_code
        # 02: outside the map, in a hole of the map, across its end, read-only, half a field
        assert code(c.read_holding_registers(mm.MAP_END, count=1)) == 2
        assert code(c.read_holding_registers(50, count=2)) == 2
        assert code(c.read_holding_registers(PANEL.address, count=PANEL.count + 1)) == 2
        assert code(c.write_register(PARAMS.address + 9, 5)) == 2  # param_revision is read-only
        assert code(c.write_register(PANEL.address, 0)) == 2
        assert code(c.write_register(RESULT.address + 1, 7)) == 2  # low word of ball_x alone
        assert code(c.write_registers(RESULT.address, [0] * (RESULT.count + 1))) == 2  # into the hole
        # 03: a value outside its field's range
        assert code(c.write_register(mm.FIELDS["thresh_low"].address, 300)) == 3
        assert server.stats.exceptions.get(2) == 7
    finally:
        c.close()


def test_exception_codes_values(server: VisionModbusServer) -> None:
    c = _client(server)
    try:
        tl = mm.FIELDS["thresh_low"].address
        assert not c.write_register(tl, 200).isError()  # within the band rule
        assert server.parameters()["thresh_low"] == 200
        assert c.write_registers(tl, [240, 230]).exception_code == 3  # low > high
        assert server.parameters()["thresh_low"] == 200  # a refused write changes nothing
        assert c.write_register(mm.FIELDS["roi_w"].address, 0).exception_code == 3
        regs = result_registers(_ok(), 1, now_ns())
        bad = list(regs)
        bad[mm.FIELDS["status"].address] = 9
        assert c.write_registers(RESULT.address, bad).exception_code == 3
        far = result_registers(_ok(x=2000.0), 1, now_ns())  # the link clamps; a raw client may not
        far[0:2] = RESULT.pack_raw({"ball_x": 200000})[0:2]
        assert c.write_registers(RESULT.address, far).exception_code == 3
        assert server.latest_position() is None  # nothing refused was published
        # 01: not a holding-register function; 0x0B: another unit
        assert c.read_input_registers(0, count=2).exception_code == 1
        assert c.read_coils(0, count=1).exception_code == 1
        assert c.read_holding_registers(0, count=2, device_id=7).exception_code == 0x0B
        assert not c.write_registers(RESULT.address, regs).isError()
        assert server.latest_position().status is BlobStatus.OK
        ex = server.stats.exceptions
        assert ex.get(3) == 4 and ex.get(1) == 2 and ex.get(11) == 1
        r = c.read_holding_registers(PANEL.address, count=PANEL.count).registers
        panel = PANEL.unpack_raw(r)
        assert panel["source_stale"] == 0 and panel["updates"] == 1 and panel["clients"] == 1
    finally:
        c.close()


def test_several_clients(server: VisionModbusServer) -> None:
    links = [PanelLink("127.0.0.1", server.port) for _ in range(3)]
    readers = [_client(server) for _ in range(2)]
    try:
        for i, link in enumerate(links):
            link.exchange(_ok(x=10.0 * (i + 1)), i, now_ns())
        assert eventually(lambda: server.stats.max_clients == 5)
        assert server.latest_position().x_mm == pytest.approx(30.0)
        for r in readers:
            assert PARAMS.unpack_raw(r.read_holding_registers(PARAMS.address, count=PARAMS.count).registers)[
                "thresh_high"] == server.parameters()["thresh_high"]
    finally:
        for x in links + readers:
            x.close()
    assert eventually(lambda: server.stats.clients == 0)


def test_reconnect_with_backoff() -> None:
    srv = VisionModbusServer("127.0.0.1", 0).start()
    port = srv.port
    link = PanelLink("127.0.0.1", port, timeout_s=0.3, backoff=Backoff(0.05, 0.4))
    srv2 = None
    try:
        link.exchange(_ok(), 1, now_ns())
        assert link.stats.connects == 1 and link.connected
        srv.stop()
        # the panel is gone: the exchange fails, then attempts are spaced by a growing wait
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:
            link.exchange(_ok(), 2, now_ns())
            time.sleep(0.01)
        st = link.stats
        assert st.drops == 1 and not link.connected
        assert 2 <= st.connect_failures <= 6, st  # 0.05, 0.1, 0.2, 0.4, 0.4 … not 100 tries
        assert st.skipped > 50
        srv2 = VisionModbusServer("127.0.0.1", port).start()  # the panel comes back on its port
        assert eventually(lambda: (link.exchange(_ok(x=77.0), 3, now_ns()), link.connected)[1], 3.0)
        assert link.stats.connects == 2
        assert eventually(lambda: srv2.latest_position() is not None)
        assert srv2.latest_position().x_mm == pytest.approx(77.0)
    finally:
        link.close()
        srv.stop()
        if srv2:
            srv2.stop()


def test_port_in_use_is_a_clear_error(server: VisionModbusServer) -> None:
    with pytest.raises(OSError, match="cannot listen"):
        VisionModbusServer("127.0.0.1", server.port).start()
    with pytest.raises(ValueError):
        VisionModbusServer(port=70000)
