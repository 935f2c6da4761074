"""The node runtime freezes start-up's objects before the loop (epl.runtime.process.freeze_heap):
a full collection over a camera node's start-up heap holds the GIL for 75-90 ms, 80 cycles at
1 ms (docs/BENCHMARKS.md, "The garbage collector"). Each probe runs in a fresh interpreter, which
has frozen nothing yet: the control."""
from __future__ import annotations

import json
import subprocess
import sys

from tests.helpers import ROOT

PROBE = """
import gc, json
from epl.device import CnDevice, MnDevice
from epl.dll.cn import CnConfig
from epl.dll.mn import CnSpec, MnConfig
from epl.profiles import node_profile
from epl.runtime.process import identity_from_od, run_cn, run_mn
from epl.transport.memory import MemoryHub

marker = {"made": "at start-up"}
before = gc.get_freeze_count()
with MemoryHub() as hub:
    if ROLE == "cn":
        od = node_profile("drive").object_dictionary()
        dev = CnDevice(hub.attach(2), CnConfig(2, identity=identity_from_od(od)), od)
        run_cn(dev, duration=0.2, status_file=None)
    else:
        od = node_profile("mn").object_dictionary()
        dev = MnDevice(hub.attach(240), [CnSpec(2)], MnConfig(), od)
        run_mn(dev, duration=0.2, status_file=None)
print(json.dumps({"before": before, "after": gc.get_freeze_count(),
                  "marker_tracked": any(o is marker for o in gc.get_objects())}))
"""


def probe(role: str) -> dict:
    out = subprocess.run([sys.executable, "-c", f"ROLE = {role!r}\n" + PROBE],
                         capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_run_cn_and_run_mn_take_start_up_out_of_the_collectors_generations() -> None:
    for role in ("cn", "mn"):
        seen = probe(role)
        assert seen["before"] == 0, seen  # a fresh interpreter: nothing frozen yet
        assert seen["after"] > 1000, seen  # the imports, the dictionary, the device
        # an object start-up made is no longer in any generation a collection scans
        assert not seen["marker_tracked"], seen
