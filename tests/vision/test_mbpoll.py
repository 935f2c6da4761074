"""An independent Modbus client (Debian's mbpoll) reads and writes the map over TCP.
mbpoll's references are 1-based: reference = PDU address + 1."""
from __future__ import annotations

import re
import subprocess


from appliances.common import modbus_map as mm
from appliances.common.modbus_map import PARAMS, BlobStatus
from appliances.mn_panel.modbus_server import VisionModbusServer
from appliances.vision_pc.modbus_client import PanelLink
from appliances.vision_pc.pipeline import BlobResult
from epl.clock import now_ns
from tests.helpers import needs_tool

pytestmark = needs_tool("mbpoll")


def mbpoll(srv: VisionModbusServer, *args: str) -> tuple[int, dict[int, int], str]:
    p = subprocess.run(["mbpoll", "-m", "tcp", "-1", "-o", "1", "-p", str(srv.port), "127.0.0.1", *args],
                       capture_output=True, text=True, timeout=10)
    values = {int(r): int(v) for r, v in re.findall(r"^\[(\d+)\]:\s+(-?\d+)", p.stdout, re.M)}
    return p.returncode, values, p.stderr


def _ref(name: str) -> str:
    return str(mm.FIELDS[name].address + 1)


def test_mbpoll_reads_and_writes_the_map(server: VisionModbusServer) -> None:
    link = PanelLink("127.0.0.1", server.port)
    link.exchange(BlobResult(BlobStatus.OK, -12.34, 250.5, 0.0, 0.0, 2000, 1, 1_000_000), 5, now_ns())
    link.close()
    # the parameter block, 16-bit
    rc, vals, _ = mbpoll(server, "-a", "1", "-r", str(PARAMS.address + 1), "-c", str(PARAMS.count))
    assert rc == 0
    assert vals[int(_ref("thresh_high"))] == server.parameters()["thresh_high"]
    assert vals[int(_ref("roi_w"))] == server.parameters()["roi_w"]
    # the ball position as 32-bit integers, high word first (-B), in 0.01 mm
    rc, vals, _ = mbpoll(server, "-a", "1", "-t", "4:int", "-B", "-r", _ref("ball_x"), "-c", "2")
    assert rc == 0 and vals[int(_ref("ball_x"))] == -1234 and vals[int(_ref("ball_y"))] == 25050
    rc, vals, _ = mbpoll(server, "-a", "1", "-r", _ref("status"))
    assert rc == 0 and vals[int(_ref("status"))] == BlobStatus.OK
    # writing a parameter as the HMI would; then the exceptions as mbpoll reports them
    rc, _, _ = mbpoll(server, "-a", "1", "-r", _ref("thresh_low"), "170")
    assert rc == 0 and server.parameters()["thresh_low"] == 170
    rc, _, err = mbpoll(server, "-a", "1", "-r", _ref("thresh_low"), "300")
    assert rc != 0 and "Illegal data value" in err and server.parameters()["thresh_low"] == 170
    rc, _, err = mbpoll(server, "-a", "1", "-r", "51")
    assert rc != 0 and "Illegal data address" in err
    rc, _, err = mbpoll(server, "-a", "1", "-r", str(mm.MAP_END + 1))
    assert rc != 0 and "Illegal data address" in err
    rc, _, err = mbpoll(server, "-a", "3", "-r", "1")
    assert rc != 0 and "Target device failed to respond" in err
