"""`eplcell cdc` -> `eplcell up --cdc` boots the cell: the panel takes its CN list, cycle and
PRes timeouts from the CDC and downloads each CN's DCF (POWERLINK/UDP on loopback, the four
POWERLINK appliances as processes)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from epl.cdc import Cdc


@pytest.mark.timeout(240)
def test_cdc_round_trip_boots_the_cell(tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parents[2]))
    cdc = tmp_path / "mnobd.cdc"
    subprocess.run([sys.executable, "-m", "eplcell", "cdc", "-o", str(cdc), "--cycle-us", "10000",
                    "--pres-timeout-us", "5000"],
                   check=True, env=env, capture_output=True, timeout=60)
    parsed = Cdc.parse(cdc.read_bytes())
    assert sorted(parsed.nodes()) == [1, 2, 3] and sorted(parsed.cns) == [1, 2, 3]
    run = tmp_path / "run"
    out = subprocess.run([sys.executable, "-m", "eplcell", "up", "--appliances", "powerlink",
                          "--transport", "udp", "--cdc", str(cdc), "--duration", "25", "--quiet",
                          "--run-dir", str(run)], env=env, capture_output=True, text=True,
                         timeout=200, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    summary = json.loads((run / "summary.json").read_text())
    assert {n: (s or {}).get("state") for n, s in summary.items()} == {
        "cn_camera": "OPERATIONAL", "cn_drive": "OPERATIONAL", "cn_io": "OPERATIONAL",
        "mn_panel": "OPERATIONAL"}, out.stderr[-2000:]
    log = (run / "mn_panel.log").read_text()
    assert "CDC" in log and "cycle 10000" in log
    for n in (1, 2, 3):  # each CN got its DCF (or reported it already had it)
        assert f"CN {n}: downloading its DCF" in log or f"CN {n}: configuration" in log
    # the cycle of the CDC everywhere (`eplcell up` reads it from the CDC)
    assert "NMT_CycleLen_U32 = 10000" in (run / "cn_drive.log").read_text()
    assert summary["mn_panel"]["cns"]["2"]["pres_received"] > 20
