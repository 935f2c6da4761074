"""The panel as a real process: MN 240 over UDP (base 127.0.13.0) with three CN processes, its
Modbus/TCP server fed by a real client, steered by SDO through the control socket, its figures
in mn_panel.app.json. The CNs are the stack's bare CNs (epltools.bare_node cn), so no plant is needed:
the drive never enables, and the test checks what the panel itself does (boot, source select,
IK target, PReq stamp, status); the enable chain with the real CN applications is test_hub's."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymodbus.client import ModbusTcpClient

from appliances.common.modbus_map import RESULT, BlobStatus
from appliances.mn_panel.objects import Source, cmd_key, status_key
from epl.clock import now_ns
from epl.runtime.control import request
from tests.helpers import free_port, wait_for

BASE = "127.0.13.0"


def sdo(sock: Path, op: str, key: tuple[int, int], data: bytes | None = None) -> dict:
    req = {"op": op, "node": 240, "index": key[0], "sub": key[1]}
    if data is not None:
        req["data"] = data.hex()
    r = request(str(sock), req, timeout=5)
    assert r["ok"], r
    return r


def read_i32(sock: Path, key) -> int:
    return int.from_bytes(bytes.fromhex(sdo(sock, "sdo_read", key)["data"]), "little",
                          signed=True)


@pytest.mark.timeout(60)
def test_panel_process_boots_takes_frame_results_and_reports(tmp_path: Path) -> None:
    port = free_port()
    sock = tmp_path / "mn_panel.sock"
    status = tmp_path / "mn_panel.status.json"
    common = ["--transport", "udp", "--udp-base", BASE, "--cycle-us", "2000", "--duration", "40"]
    procs = [subprocess.Popen([sys.executable, "-m", "epltools.bare_node", "cn", "--node-id", str(n),
                               "--members", "240,1,2,3", *common],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for n in (1, 2, 3)]
    log = open(tmp_path / "mn_panel.log", "w")
    procs.append(subprocess.Popen(
        [sys.executable, "-m", "appliances.mn_panel", *common, "--status-file", str(status),
         "--control", str(sock), "--modbus-port", str(port), "--source", "event",
         "--pres-timeout-us", "1500"], stdout=log, stderr=subprocess.STDOUT))
    client = None
    try:
        wait_for(lambda: json.loads(status.read_text())["state"] == "OPERATIONAL", 20,
                 "the MN OPERATIONAL")
        app_file = tmp_path / "mn_panel.app.json"
        app = wait_for(lambda: json.loads(app_file.read_text()), 5, "mn_panel.app.json")
        assert app["loop"]["source"] == "EVENT" and app["modbus"]["port"] == port
        # the bare camera sends no ball: nothing usable
        assert app["loop"]["last_error"] == "NO_DATA" and app["loop"]["samples_used"] == 0
        # the HMI selects the frame source by SDO to the MN's own dictionary
        sdo(sock, "sdo_write", cmd_key("Source_U8"), bytes([int(Source.FRAME)]))
        client = ModbusTcpClient("127.0.0.1", port=port, timeout=2, retries=0)
        assert client.connect()
        for i in range(20):  # the vision PC, a result per frame
            regs = RESULT.pack_raw(RESULT.to_raw({
                "ball_x": 120.0 + i, "ball_y": 180.0, "frame_counter": i,
                "frame_ts": now_ns() - 8_000_000, "status": BlobStatus.OK, "blob_count": 1,
                "blob_area": 300, "pipeline_us": 900}))
            assert not client.write_registers(RESULT.address, regs).isError()
            time.sleep(0.016)
        wait_for(lambda: read_i32(sock, status_key("TargetX_I32")) == 139_000, 5,
                 "the last frame result as the target")
        assert read_i32(sock, status_key("TargetY_I32")) == 180_000
        app = wait_for(lambda: (a := json.loads(app_file.read_text()))["modbus"]["updates"] >= 20
                       and a["loop"]["latency"]["samples"] >= 10 and a, 5, "latency samples")
        lat = app["loop"]["latency"]
        # frame stamped 8 ms before the write: sensor -> PReq is at least that
        assert 8_000 <= lat["sensor_to_preq_us"]["p50"] < 500_000
        assert 0 < lat["arrival_to_preq_us"]["p50"] < lat["sensor_to_preq_us"]["p50"]
        assert app["loop"]["out_of_workspace"] == 0
        # an out-of-reach result is refused and counted, the target stays
        regs = RESULT.pack_raw(RESULT.to_raw({
            "ball_x": 125.0, "ball_y": -100.0,  # in front of motor 1
            "frame_counter": 99, "frame_ts": now_ns(),
            "status": BlobStatus.OK}))
        assert not client.write_registers(RESULT.address, regs).isError()
        wait_for(lambda: read_i32(sock, status_key("OutOfWorkspace_U32")) == 1, 5,
                 "the refusal counted")
        assert read_i32(sock, status_key("TargetX_I32")) == 139_000
        # a value out of the object's limits is refused by SDO
        r = request(str(sock), {"op": "sdo_write", "node": 240, "index": 0x2000, "sub": 1,
                                "data": "07"}, timeout=5)
        assert not r["ok"] and r.get("abort_code")
    finally:
        if client is not None:
            client.close()
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        log.close()
    assert procs[-1].returncode == 0, (tmp_path / "mn_panel.log").read_text()[-3000:]
