"""No transparent huge pages for the cell's processes (epl.runtime.realtime): khugepaged's
collapsing of numpy's huge-page regions held a core for up to 3.6 ms on this kernel, and a
SCHED_FIFO node on that core waited it out (docs/BENCHMARKS.md, "khugepaged")."""
from __future__ import annotations

import subprocess
import sys

import pytest

from tests.helpers import ROOT


def thp_enabled(status: str) -> int:
    line = next((ln for ln in status.splitlines() if ln.startswith("THP_enabled:")), None)
    if line is None:
        pytest.skip("this kernel's /proc/PID/status has no THP_enabled (before 5.0)")
    return int(line.split()[1])


#: each probe starts with THP allowed again (PR_SET_THP_DISABLE, 0): the flag is inherited, and
#: the test process may have it off already (a test before it started a Cell in-process)
ALLOW = "import ctypes; ctypes.CDLL(None).prctl(41, 0, 0, 0, 0); "


def run(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", ALLOW + code], capture_output=True, text=True,
                         timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def test_a_plain_process_may_have_them() -> None:
    # the baseline the next tests change: otherwise they would pass on any kernel
    assert thp_enabled(run("print(open('/proc/self/status').read())")) == 1


def test_a_node_process_has_none_and_passes_that_on() -> None:
    code = ("import subprocess; from epl.runtime.process import setup_process; "
            "setup_process('warning', False, None); print(open('/proc/self/status').read()); "
            "print('--child--'); print(subprocess.run(['cat', '/proc/self/status'], "
            "capture_output=True, text=True).stdout)")
    own, child = run(code).split("--child--")
    assert thp_enabled(own) == 0
    assert thp_enabled(child) == 0  # the cell starts its processes from one that has it off


def test_realtime_reports_it() -> None:
    code = ("from epl.runtime.realtime import apply_realtime; import os; "
            "print(apply_realtime(os.sched_getparam(0).sched_priority or 1)); "
            "print(open('/proc/self/status').read())")
    report, status = run(code).split("\n", 1)
    assert "no THP" in report
    assert thp_enabled(status) == 0
