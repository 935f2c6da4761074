"""The HMI in headless Chromium against a real cell (tests/hmi/cell.py: plant, the three CN
appliances and the panel as processes, in network namespaces as root), opened at the host
address `eplcell up` prints (127.0.0.1, forwarded to the panel's UNIX socket), as a user's own
browser would.

Checked through the page: it loads from the running panel and goes live (SSE), the cycle counter
and the ball position move; the reset acknowledgement button (with the token) brings the safety
relay to RUN; switching the LDSI preset on the page changes the camera CN's dictionary, read back
by SDO through the MN's control socket; a change without the token is refused with 403 and
changes nothing. Skipped when Chromium (Debian `chromium`) or Playwright is absent.
HMI_SCREENSHOT=path saves a screenshot of the page (docs/hmi.png is made so).
"""
from __future__ import annotations

import json
import os
import re
import shutil
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from epl.runtime.control import request
from tests.helpers import ink_by_panel, missing_tool, pip_hint
from tests.hmi.cell import HmiCell

#: Debian's chromium (Playwright drives it; never `playwright install`)
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run"]

pw = pytest.importorskip("playwright.sync_api", reason="playwright is not installed: "
                         + pip_hint() + " (never `playwright install`: the test drives "
                         "Debian's chromium)")
if missing_tool("chromium"):
    pytest.skip(missing_tool("chromium"), allow_module_level=True)


def camera_preset(sock: Path) -> int:
    r = request(str(sock), {"op": "sdo_read", "node": 1, "index": 0x2010, "sub": 0}, timeout=20)
    assert r["ok"], r
    return bytes.fromhex(r["data"])[0]


def post(url: str, body: dict, token: str | None) -> int:
    req = urllib.request.Request(url + "api/set", data=json.dumps(body).encode(), method="POST",
                                 headers={"Content-Type": "application/json",
                                          **({"X-HMI-Token": token} if token else {})})
    try:
        with urllib.request.urlopen(req, timeout=20) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code


def dd(page, label: str) -> str:
    """The value next to a label in one of the page's key/value lists."""
    return page.locator(f"dt:text-is('{label}') + dd").first.inner_text()


@pytest.mark.timeout(240)
def test_page_live_preset_by_sdo_and_token(tmp_path: Path) -> None:
    with HmiCell(tmp_path) as cell, pw.sync_playwright() as p:
        cell.wait_operational(120)
        assert cell.url.startswith("http://127.0.0.1:"), cell.url  # the host's, in every mode
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1500, "height": 860})
            page.goto(cell.url + "#token=" + cell.token)
            page.wait_for_function("document.getElementById('conn').textContent === 'live'",
                                   timeout=15_000)
            page.wait_for_function(
                "document.getElementById('mnstate').textContent === 'MN OPERATIONAL'",
                timeout=15_000)
            assert page.locator("#nodes tbody tr").count() == 3
            c0 = int(dd(page, "cycles"))
            time.sleep(1.0)
            c1 = int(dd(page, "cycles"))
            assert c1 > c0 + 100, (c0, c1)  # ≈ 500 cycles/s at 2 ms

            # the operator's reset acknowledgement: the relay closes, the valves blow
            page.click("#resetAck")
            page.wait_for_function("document.getElementById('msg').textContent"
                                   ".startsWith('applied')", timeout=20_000)
            page.wait_for_function(
                "document.getElementById('safety').textContent === 'safety RUN'",
                timeout=20_000)
            # the ball moves (event path, camera TPDO mirror -> mm)
            seen: set[str] = set()
            end = time.monotonic() + 40
            while time.monotonic() < end and len(seen) < 3:
                txt = dd(page, "event path")
                if re.match(r"-?\d", txt):
                    seen.add(txt)
                time.sleep(0.3)
            assert len(seen) >= 3, f"the event-path position did not move: {seen}"
            assert page.locator("#arm1").get_attribute("points")  # the robot is drawn
            # ... and seen: the table view's picture has the robot and the ball in colour
            shot = tmp_path / "hmi-table.png"
            page.screenshot(path=str(shot), clip=page.locator("#table").bounding_box(),
                            timeout=60_000)
            ink = ink_by_panel(shot, 1)[0]
            assert ink > 2000, f"the table view shows no robot or ball ({ink} coloured pixels)"

            # the LDSI preset: the page -> SDO to the camera CN -> its OD
            for value in (2, 0):
                page.select_option("#ldsi", str(value))
                page.wait_for_function(
                    "document.getElementById('msg').textContent.startsWith('applied') "
                    "&& document.getElementById('msg').textContent.includes('ldsi_preset')",
                    timeout=30_000)
                assert camera_preset(cell.sock) == value
            if os.environ.get("HMI_SCREENSHOT"):
                page.select_option("#ldsi", "1")
                page.wait_for_function("document.getElementById('msg').textContent"
                                       ".includes('\"ldsi_preset\":1')", timeout=30_000)
                time.sleep(1.0)
                page.screenshot(path=os.environ["HMI_SCREENSHOT"], full_page=True)

            # without the token: refused on the page, and by the API, and nothing changed
            path_before = json.loads(urllib.request.urlopen(cell.url + "api/state",
                                                            timeout=10).read())["command"]["path"]
            page.fill("#token", "")
            page.dispatch_event("#token", "change")
            page.select_option("#path", "3" if path_before != 3 else "2")
            page.wait_for_function("document.getElementById('msg').textContent"
                                   ".startsWith('refused (403)')", timeout=15_000)
            assert post(cell.url, {"path": 2}, None) == 403
            assert post(cell.url, {"path": 2}, "wrong-token") == 403
            assert post(cell.url, {"ldsi_preset": 2}, None) == 403
            # the snapshot is rebuilt a few times a second: give it a moment to count them all
            for _ in range(20):
                state = json.loads(urllib.request.urlopen(cell.url + "api/state",
                                                          timeout=10).read())
                if state["hmi"]["refused"] >= 4:
                    break
                time.sleep(0.1)
            assert state["command"]["path"] == path_before
            assert state["hmi"]["refused"] >= 4
            assert camera_preset(cell.sock) == (1 if os.environ.get("HMI_SCREENSHOT") else 0)
            # every accepted change is in the panel's log with its value
            log = (tmp_path / "mn_panel.log").read_text()
            assert "HMI change" in log and "ldsi_preset = 2" in log and "reset_ack = 1" in log
        finally:
            browser.close()
        assert all(v is None for v in cell.alive().values()), cell.alive()
