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


LOCK_PROBE = """
import mmap
from epl.runtime.realtime import lock_memory
def rss_kib():
    return next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmRSS"))
old = mmap.mmap(-1, 64 << 20)  # mapped before, never touched (OpenBLAS's buffer, say)
why = lock_memory()
assert why is None, why
r0 = rss_kib()
old[: 8 << 20] = b"x" * (8 << 20)  # touched later: it comes in (and stays locked)
r1 = rss_kib()
new = mmap.mmap(-1, 16 << 20)  # mapped later: in and locked at once, no fault in the cycle
r2 = rss_kib()
locked = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmLck"))
print(r1 - r0, r2 - r1, locked >= (64 + 16) << 10)
"""


@pytest.mark.skipif(os.geteuid() != 0, reason="mlockall of this much needs root")
def test_memory_is_locked_as_touched_before_the_call_and_at_once_after() -> None:
    """The old untouched mapping does not come in with the lock (it cost a CN 160 MiB), the new
    one comes in whole; both are locked."""
    out = subprocess.run([sys.executable, "-c", LOCK_PROBE], capture_output=True, text=True,
                         timeout=30, cwd=os.path.dirname(os.path.dirname(os.path.dirname(
                             os.path.abspath(__file__)))))
    assert out.returncode == 0, out.stderr
    touched, mapped, locked = out.stdout.split()
    assert 8 << 10 <= int(touched) < 10 << 10  # the 8 MiB touched, not the other 56
    assert int(mapped) >= 16 << 10
    assert locked == "True"
