"""With --rt the MN's process runs above the CNs' (epl.runtime.realtime): its cycle paces them."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from appliances.common.node_cli import MnOptions, NodeOptions
from epl.runtime.realtime import CN_PRIORITY, MN_PRIORITY

PROBE = ("import os, threading; from epl.runtime.process import setup_process; "
         "setup_process('warning', True, None, {prio}); "
         "t = threading.Thread(target=lambda: print(os.sched_getparam(0).sched_priority)); "
         "t.start(); t.join(); "
         "print(os.sched_getscheduler(0) == os.SCHED_FIFO, os.sched_getparam(0).sched_priority)")


def test_the_mn_is_above_the_cns() -> None:
    assert MnOptions.rt_priority == MN_PRIORITY > NodeOptions.rt_priority == CN_PRIORITY


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root")
@pytest.mark.parametrize("prio", [MN_PRIORITY, CN_PRIORITY])
def test_a_node_process_and_its_threads_get_its_priority(prio: int) -> None:
    out = subprocess.run([sys.executable, "-c", PROBE.format(prio=prio)], capture_output=True,
                         text=True, timeout=30, cwd=os.path.dirname(os.path.dirname(
                             os.path.dirname(os.path.abspath(__file__)))))
    assert out.returncode == 0, out.stderr
    thread_prio, line = out.stdout.split("\n")[:2]
    assert int(thread_prio) == prio  # a thread it starts inherits it (zenoh's do too)
    assert line == f"True {prio}"
