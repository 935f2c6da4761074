"""The MN's boot-up never leaves a CN stuck, with the fault relay on a running cell (the four
POWERLINK appliances in namespaces): loss, delay, duplication on one CN's link, one episode
after the other, each through `eplcell fault impair ... --for S`; after each every node is
OPERATIONAL again, the MN's boot step of every CN too. The first episode is the stuck CN of the
5 % loss run (`eplcell fault loss cn_drive 5 --for 8`).

5 ms cycle, 1.5 ms PRes timeout: the 2-core machine is shared (see tests/faults)."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from eplcell.cell import Cell, can_use_netns

pytestmark = pytest.mark.skipif(can_use_netns() is not None,
                                reason=f"needs root and ip netns: {can_use_netns()}")
CYCLE_US = 5000

EPISODES = [  # (node, impairment options, seconds)
    ("cn_drive", ["--loss", "5"], 8),
    ("cn_io", ["--loss", "30"], 4),
    ("cn_camera", ["--delay", "3", "--jitter", "2"], 4),
    ("cn_drive", ["--duplicate", "30"], 4),
    ("cn_io", ["--loss", "10", "--delay", "1", "--jitter", "1", "--duplicate", "10"], 4),
]


def _all_operational(cell: Cell) -> bool:
    st = cell.statuses()
    if any(s is None or s.get("state") != "OPERATIONAL" for s in st.values()):
        return False
    return all(v.get("boot_step") == "OPERATIONAL" for v in st["mn_panel"]["cns"].values())


def _wait(cell: Cell, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if _all_operational(cell):
            return True
        time.sleep(0.1)
    return False


@pytest.mark.timeout(400)
@pytest.mark.parametrize("seed", [1, 2])
def test_every_cn_operational_after_each_fault(tmp_path: Path, seed: int) -> None:
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parents[2]))
    with Cell(str(tmp_path / "run"), "raw", CYCLE_US,
              extra_args={"mn_panel": ["--pres-timeout-us", "1500"]}) as cell:
        assert _wait(cell, 40), cell.statuses()
        for node, opts, seconds in EPISODES:
            subprocess.run([sys.executable, "-m", "eplcell", "fault", "impair", node, *opts,
                            "--seed", str(seed), "--for", str(seconds), "--run-dir",
                            str(cell.run_dir)], check=True, env=env, timeout=seconds + 30,
                           capture_output=True)
            ok = _wait(cell, 30)
            st = cell.statuses()
            assert ok, (node, opts, {n: (s or {}).get("state") for n, s in st.items()},
                        st["mn_panel"]["cns"])
        assert not cell.failed()
