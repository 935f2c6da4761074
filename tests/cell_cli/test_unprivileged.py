"""`eplcell up` as a plain user: no root, yet the same cell, with real Ethernet frames between
network namespaces, in a user namespace of the user's own (eplcell/sandbox.py)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from eplcell import sandbox
from eplcell.topology import APPLIANCES
from tests.helpers import ROOT, as_plain_user

pytestmark = [pytest.mark.netns, pytest.mark.slow]


def _netns() -> set[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    return {line.split()[0] for line in out.splitlines() if line.strip()}


@pytest.mark.timeout(420)
def test_a_plain_user_runs_the_whole_cell_on_raw_ethernet_in_namespaces() -> None:
    why = sandbox.unavailable_reason()
    if why:
        pytest.skip(why)
    work = Path(tempfile.mkdtemp(prefix="eplcell-user-"))
    work.chmod(0o777)
    run = work / "run"
    env = {"HOME": str(work), "NUMBA_CACHE_DIR": str(work / "numba"), "PYTHONPATH": str(ROOT),
           "PATH": os.environ.get("PATH", "/usr/bin:/bin")}
    cmd = as_plain_user([sys.executable, "-m", "eplcell", "up", "--duration", "20", "--quiet",
                         "--run-dir", str(run)], env)
    if isinstance(cmd, str):
        pytest.skip(cmd)
    before = _netns()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=400, cwd=work)
        out = r.stdout + r.stderr
        assert r.returncode == 0, out[-3000:]
        assert "user namespace of your own" in out and "(raw)" in out, out[-2000:]
        summary = json.loads((run / "summary.json").read_text())
        states = {name: s.get("state") for name, s in summary.items() if s and "state" in s}
        assert states["mn_panel"] == "OPERATIONAL", states
        # every CN booted to OPERATIONAL and answered; without real-time priorities the MN
        # loses a CN now and then (docs/BENCHMARKS.md, "Without root"): one not OPERATIONAL
        # at the end is one the MN lost and is booting again, never one it gave up on
        seen = summary["mn_panel"]["cns"]
        for name in ("cn_camera", "cn_drive", "cn_io"):
            log = (run / f"{name}.log").read_text()
            assert "-> OPERATIONAL" in log, (name, log[-2000:])
            mn_view = seen[str(APPLIANCES[name])]
            assert mn_view["pres_received"] > 0, (name, mn_view)
            assert states[name] == "OPERATIONAL" or mn_view["lost"] > 0, (name, states, mn_view)
        topo = json.loads((run / "topology.json").read_text())
        assert topo["transport"] == "raw"
        # the run folder is the plain user's; its namespaces were never the host's, and none is
        # left anywhere: they lived in the sandbox's own /run/netns
        assert os.stat(run / "summary.json").st_uid == 65534
        ours = {n["netns"] for n in topo["nodes"].values() if n.get("netns")}
        assert ours and not ours & (_netns() | before)
    finally:
        shutil.rmtree(work, ignore_errors=True)
