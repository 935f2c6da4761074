"""Without real time the MN's cycle thread asks the fair scheduler for a short slice, and only
that thread (epl.runtime.realtime.request_short_slice, epl.runtime.process.enter_cycle): as a
plain user it cut the skipped 1 ms cycles from 4-8 % to 1-2 % (docs/BENCHMARKS.md, "Without
root: a short slice for the MN's cycle thread")."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from epl.runtime.realtime import CYCLE_SLICE_NS
from tests.helpers import ROOT

#: prints {"slices": {thread: se.slice in ns}, "policy_fifo": ...} of the thread that runs CALL
#: and of two side threads, one started before CALL and one by it
PROBE = """
import json, os, threading
from epl.runtime import process
from epl.runtime.realtime import request_short_slice

def slice_of(tid):
    for line in open(f"/proc/self/task/{tid}/sched"):
        if line.startswith("se.slice"):
            return int(line.split()[-1])
    return None

go, tids = threading.Event(), {}
def side(role):
    tids[role] = threading.get_native_id()
    go.wait(30)
before = threading.Thread(target=side, args=("started_before",)); before.start()
PREPARE
out = {}
def body():
    after = threading.Thread(target=side, args=("started_by_it",)); after.start()
    while len(tids) < 2:
        pass
    out["slices"] = {"it": slice_of(threading.get_native_id()),
                     **{r: slice_of(t) for r, t in tids.items()}}
    out["policy_fifo"] = os.sched_getscheduler(0) == os.SCHED_FIFO
    go.set(); after.join()
CALL
before.join()
print(json.dumps(out))
"""


def probe(call: str, prepare: str = "pass") -> dict:
    code = PROBE.replace("PREPARE", prepare).replace("CALL", call)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       cwd=ROOT)
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def slices(call: str) -> dict:
    s = probe(call)["slices"]
    if s["it"] is None:
        pytest.skip("this kernel's /proc/PID/task/TID/sched shows no se.slice (before 6.12)")
    return s


def test_the_mn_cycle_thread_gets_it_and_the_side_threads_keep_theirs() -> None:
    s = slices("process.enter_cycle(body, short_slice=True)")
    if s["it"] != CYCLE_SLICE_NS:
        pytest.skip(f"the kernel keeps its own slice ({s['it']} ns): no custom fair slices "
                    "(Linux < 6.12)")
    # zenoh's, the status writer's and the control socket's threads start before the cycle
    assert s["started_before"] != CYCLE_SLICE_NS
    # a thread inherits its starter's slice: which is why the cycle thread asks last
    assert s["started_by_it"] == CYCLE_SLICE_NS


def test_a_cn_keeps_the_default_slice() -> None:
    s = slices("process.enter_cycle(body)")
    assert s["it"] == s["started_before"] != CYCLE_SLICE_NS


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root")
def test_a_real_time_thread_is_left_as_it_is() -> None:
    # sched_setattr with SCHED_OTHER would take a --rt node off SCHED_FIFO
    out = probe("out['asked'] = request_short_slice(); body()",
                prepare="os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))")
    assert out["asked"] is False
    assert out["policy_fifo"]
