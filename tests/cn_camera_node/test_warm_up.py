"""warm_up leaves nothing to compile: after it, a real stream through the camera's application
(hot-pixel mask learning and masking, LDSI, the tracker in either mode) adds no numba
specialisation. A kernel first compiled inside the loop holds the node's thread for seconds and
gets the CN dropped (seen with the fresh tracker, which warm_up once missed; a plain user's
first run compiled it live), and one first loaded from the cache there still holds it for ms
(the light-on burst's large read-only batch: 15 ms, and the camera was dropped at the boot)."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from tests.helpers import ROOT

# in a fresh interpreter: specialisations that other tests compiled in this one would hide a miss
PROBE = textwrap.dedent("""
    import json, sys
    import numba
    from appliances.cn_camera import hotpixel, ldsi, node, tracker
    from appliances.cn_camera import process_data as pd
    from tests.cn_camera_node.helpers import samples, scene

    def signatures():
        out = {}
        for mod in (hotpixel, ldsi, tracker):
            for name, fn in vars(mod).items():
                if isinstance(fn, numba.core.registry.CPUDispatcher):
                    out[f"{mod.__name__}.{name}"] = sorted(map(str, fn.signatures))
        return out

    node.warm_up()
    warm = signatures()
    # hot pixels, and a learning time the stream outlasts: the mask then drops events, the
    # path the cell's camera takes from 2 s on (its first call stalled the node for ~3-5 ms)
    msgs = samples(scene(duration_s=0.3, seed=5, hot_pixels=3, hot_hz=400.0).events)
    for mode in (0, 1):
        app = node.CameraApp(pd.object_dictionary())
        app.tracker.set_params(mode=mode)
        app.hot.learn_ms = 100
        app.hot.restart()
        for m in msgs:
            app.process(m["events"])
            # a batch of one event: its fields are C-contiguous, a specialisation of its own
            # (the cell's quiet ticks send such batches; compiled in the loop, it got the
            # camera dropped on a first run)
            app.process(m["events"][:1])
        assert app.counters.positions, f"mode {mode}: the stream gave no position"
        assert app.hot.dropped, f"mode {mode}: the mask found no hot pixel to drop"
    # the table's light coming on floods the sensor: one 1 ms batch of ~21,000 events, a
    # read-only view as every decoded batch, takes LDSI's large-batch path (more outputs
    # possible than its small path holds); its first call loaded that path's read-only
    # specialisation in the loop (15 ms: the camera dropped at the boot), or compiled it (1 s)
    import numpy as np
    from appliances.common.events import EVENT_DTYPE

    rng = np.random.default_rng(3)
    n = 21_000
    burst = np.zeros(n, EVENT_DTYPE)
    burst["x"], burst["y"] = rng.integers(1, 127, n), rng.integers(1, 127, n)
    burst["t"] = 400_000 + np.sort(rng.integers(0, 1000, n))
    burst = np.frombuffer(burst.tobytes(), dtype=EVENT_DTYPE)
    assert n * (2 * app.ldsi.params.DL + 1) ** 2 > ldsi._SMALL
    for learning in (True, False):  # the mask passes the batch through while it learns
        app = node.CameraApp(pd.object_dictionary())
        if not learning:
            app.hot.learn_ms = 0
            app.hot.restart()
        app.process(burst)
    after = signatures()
    json.dump({k: v for k, v in after.items() if v != warm.get(k)}, sys.stdout)
""")


@pytest.mark.timeout(300)
def test_nothing_compiles_after_warm_up() -> None:
    r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                       cwd=ROOT, timeout=280)
    assert r.returncode == 0, r.stderr[-2000:]
    compiled_late = json.loads(r.stdout)
    assert compiled_late == {}, compiled_late
