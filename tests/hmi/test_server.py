"""The HMI server in process, on an ephemeral port, over a real PanelApp (its dictionary and
control loop on an MN device over the in-memory transport, whose cycle does not run): routes,
the token, bad input, changes reaching the OD, the stream's pace."""
from __future__ import annotations

import json
import socket
import time
import urllib.error
import urllib.request

import pytest

from appliances.mn_panel.app import PanelApp, PanelConfig
from appliances.mn_panel.hmi.server import HmiServer, load_or_create_token
from appliances.mn_panel.objects import Motion, Source, cmd_key
from epl.device import MnDevice
from epl.dll.mn import MnConfig
from epl.runtime.process import cn_specs_from_od
from epl.transport.memory import MemoryHub
from tests.helpers import http_get

TOKEN = "s3cret-token"


@pytest.fixture
def hmi():
    app = PanelApp(PanelConfig(modbus_host=None), (1, 2, 3))
    srv = HmiServer(app, "127.0.0.1", 0, TOKEN).start()
    yield app, srv, f"http://127.0.0.1:{srv.port}/"
    srv.stop()


def post(url: str, body: bytes, token: str | None = TOKEN) -> tuple[int, dict]:
    req = urllib.request.Request(url + "api/set", data=body, method="POST",
                                 headers={"X-HMI-Token": token} if token else {})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def test_routes_and_static(hmi) -> None:
    _, _, url = hmi
    code, body = http_get(url)
    assert code == 200 and b"/static/hmi.js" in body
    assert http_get(url + "static/hmi.js")[0] == 200 and http_get(url + "static/hmi.css")[0] == 200
    assert http_get(url + "static/../server.py")[0] == 404
    assert http_get(url + "static/nope.js")[0] == 404 and http_get(url + "nope")[0] == 404
    code, body = http_get(url + "api/state")
    snap = json.loads(body)
    assert code == 200 and snap["mn"] is None and snap["geometry"]["table_mm"] == [400.0, 300.0]


def test_changes_need_the_token_and_reach_the_od(hmi) -> None:
    app, srv, url = hmi
    body = json.dumps({"path": 3}).encode()
    assert post(url, body, None)[0] == 403
    assert post(url, body, "wrong")[0] == 403
    assert srv.refused == 2
    code, r = post(url, body)  # right token, but no cycle yet
    assert code == 400 and "not started" in r["error"]
    code, r = post(url, b'{"ldsi_preset": 1}')
    assert code == 400 and "not started" in r["error"]
    od = app.build_od(1000)
    hub = MemoryHub()
    app.attach(MnDevice(hub.attach(240), cn_specs_from_od(od, (1, 2, 3)), MnConfig(), od))
    code, r = post(url, json.dumps({"path": 3, "speed": "high", "source": "manual",
                                    "manual_x": 210.5, "light": 0, "motion": "profile"}).encode())
    assert code == 200 and r["applied"]["manual_x"] == 210.5, r
    v = od.values
    assert v[cmd_key("Path_U8")] == 3 and v[cmd_key("Speed_U8")] == 2
    assert v[cmd_key("Source_U8")] == Source.MANUAL and v[cmd_key("ManualX_I32")] == 210_500
    assert v[cmd_key("Light_U8")] == 0 and v[cmd_key("MotionMode_U8")] == Motion.PROFILE
    # refused: out of range, unknown, malformed; the value stays
    for bad in (b'{"path": 7}', b'{"speed": "fast"}', b'{"motion": "jerky"}', b'{"colour": 1}',
                b'not json', b'[]',
                b'{"vision": {"roi_x": 1}}', b'{"light": true}'):
        code, r = post(url, bad)
        assert code == 400 and r["ok"] is False, (bad, r)
    assert v[cmd_key("Path_U8")] == 3
    snap = json.loads(http_get(url + "api/state")[1])
    assert [c["name"] for c in snap["changes"]][-6:] == ["path", "speed", "source", "manual_x",
                                                         "light", "motion"]
    assert snap["command"]["motion"] == "profile"


def test_stream_paces_at_30_hz(hmi) -> None:
    _, srv, _ = hmi
    with socket.create_connection(("127.0.0.1", srv.port), timeout=5) as s:
        s.sendall(b"GET /api/stream HTTP/1.1\r\nHost: x\r\n\r\n")
        buf, t0 = b"", time.monotonic()
        while buf.count(b"\n\ndata: ") < 15 and time.monotonic() - t0 < 5:
            buf += s.recv(65536)
        dt = time.monotonic() - t0
    assert buf.startswith(b"HTTP/1.1 200 OK") and b"text/event-stream" in buf
    assert 0.3 < dt < 2.0, dt  # 15 events at 30 Hz ≈ 0.5 s: paced, not a burst
    body = buf.split(b"data: ", 2)[1].split(b"\n\n", 1)[0]
    assert "geometry" in json.loads(body)


def test_bad_http_is_answered_not_fatal(hmi) -> None:
    _, srv, url = hmi
    for raw in (b"GARBAGE\r\n\r\n", b"POST /api/set HTTP/1.1\r\nContent-Length: x\r\n\r\n",
                b"POST /api/set HTTP/1.1\r\nContent-Length: 999999\r\n\r\n",
                b"DELETE / HTTP/1.1\r\n\r\n"):
        with socket.create_connection(("127.0.0.1", srv.port), timeout=5) as s:
            s.sendall(raw)
            assert s.recv(200).split(b" ")[1] in (b"400", b"405", b"413")
    assert http_get(url + "api/state")[0] == 200


def test_token_file_created_once(tmp_path) -> None:
    p = tmp_path / "hmi.token"
    t = load_or_create_token(p)
    assert len(t) >= 20 and (p.stat().st_mode & 0o777) == 0o600
    assert load_or_create_token(p) == t
