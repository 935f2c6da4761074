"""The cycle with and without a browser on the HMI: ``python -m tests.hmi.measure_cycle [S]``.

One cell (tests/hmi/cell.py, HMI on), windows of S seconds alternating: no browser, headless
Chromium on the page (SSE at 30 Hz), ... Per window: cycles, cycles skipped (0x1C02), CNs lost,
PReq->PRes p50/p99 per CN (the MN's rings, last 4096 samples), from mn_panel.status.json.
HMI_CLIENT=curl: a plain SSE client instead of
Chromium (the panel's own share). Prints one JSON line per window. The host is shared: compare neighbouring windows.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tests.helpers import read_json
from tests.hmi.cell import HmiCell
from tests.hmi.test_browser import CHROMIUM, FLAGS


def figures(run: Path) -> dict:
    s = read_json(run / "mn_panel.status.json")
    return {"cycles": s["counters"]["cycles"], "skipped": s["counters"]["cycles_skipped"],
            "lost": sum(c["lost"] for c in s["cns"].values()),
            "pres_us": {n: [round(c["pres_latency_us"]["p50"], 1),
                            round(c["pres_latency_us"]["p99"], 1)] for n, c in s["cns"].items()}}


def main(window: float = 20.0, pairs: int = 2) -> None:
    from playwright.sync_api import sync_playwright

    run = Path(tempfile.mkdtemp(prefix="hmi-measure-"))
    with HmiCell(run) as cell, sync_playwright() as p:
        cell.wait_operational(120)
        time.sleep(3)
        for i in range(2 * pairs):
            browser = page = curl = None
            if i % 2 and os.environ.get("HMI_CLIENT") == "curl":  # the panel's share only
                curl = subprocess.Popen(["curl", "-sN", cell.url + "api/stream", "-o",
                                         os.devnull])
            elif i % 2:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
                page = browser.new_page(viewport={"width": 1500, "height": 860})
                page.goto(cell.url)
                page.wait_for_function("document.getElementById('conn').textContent==='live'")
            a = figures(run)
            time.sleep(window)
            b = figures(run)
            if browser is not None:
                browser.close()
            if curl is not None:
                curl.terminate()
                curl.wait(5)
            cyc = b["cycles"] - a["cycles"]
            print(json.dumps({"browser": bool(i % 2), "seconds": window, "cycles": cyc,
                              "skipped": b["skipped"] - a["skipped"],
                              "skipped_pct": round(100 * (b["skipped"] - a["skipped"])
                                                   / max(1, cyc + b["skipped"] - a["skipped"]), 2),
                              "cn_lost": b["lost"] - a["lost"], "pres_p50_p99_us": b["pres_us"]}),
                  flush=True)


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 20.0,
         int(sys.argv[2]) if len(sys.argv) > 2 else 2)
