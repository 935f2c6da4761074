"""StatusWriter: the last write at stop never races the side thread's (both use one tmp file)."""
from __future__ import annotations

import json
import time

from epl.runtime.status import StatusWriter


def test_stop_joins_the_thread_before_its_last_write(tmp_path):
    path = tmp_path / "s.json"
    n = {"i": 0}

    def snap() -> dict:
        n["i"] += 1
        return {"i": n["i"], "pad": "x" * 200_000}  # a slow-ish write, to widen the window

    for _ in range(30):
        w = StatusWriter(str(path), snap, period_s=0.0005)
        w.start()
        w.stop()  # raised FileNotFoundError now and then when both renamed the same tmp
        assert json.loads(path.read_text())["i"] == n["i"]
        assert not w._thread.is_alive()


def test_the_last_write_is_the_final_snapshot(tmp_path):
    path = tmp_path / "s.json"
    w = StatusWriter(str(path), lambda: {"live": True}, period_s=0.01,
                     final=lambda: {"live": False})
    w.start()
    for _ in range(200):
        if path.exists():
            break
        time.sleep(0.01)
    assert json.loads(path.read_text()) == {"live": True}
    w.stop()
    assert json.loads(path.read_text()) == {"live": False}


def test_a_runs_samples_are_saved_once_at_stop_beside_the_app_status(tmp_path):
    saved = []
    w = StatusWriter(str(tmp_path / "cn_camera.app.json"), lambda: {}, period_s=0.01,
                     save_samples=saved.append)
    w.start()
    time.sleep(0.05)
    assert saved == []  # not while the run goes on
    w.stop()
    assert saved == [str(tmp_path / "cn_camera.latency.npz")]
    StatusWriter(None, lambda: {}, save_samples=saved.append).stop()  # no status file: none
    assert len(saved) == 1


def test_the_mn_live_snapshot_summarises_a_bounded_number_of_cns_in_turn():
    """MnStatus.live computes SUMMARIES_PER_SNAPSHOT PRes summaries anew, round robin (its cost
    does not grow with the segment); complete computes every one; a CN never summarised yet
    gets its summary at once."""
    from epl.dll.mn import CnSpec, ManagingNode
    from epl.runtime.status import SUMMARIES_PER_SNAPSHOT as K, MnStatus, mn_snapshot
    from epl.transport.memory import MemoryHub

    n_cns = 2 * K + 3
    with MemoryHub() as hub:
        mn = ManagingNode(hub.attach(240), [CnSpec(i) for i in range(1, n_cns + 1)])
        status = MnStatus(mn)
        first = status.live()  # nothing summarised before: every CN's summary now
        assert all(c["pres_latency_us"]["n"] == 0 for c in first["cns"].values())
        for ring in mn.pres_latency_ns.values():
            ring.append(50_000)
        fresh = []
        for _ in range(3):
            snap = status.live()
            fresh.append({n for n, c in snap["cns"].items() if c["pres_latency_us"]["n"] == 1})
        assert [len(f) for f in fresh] == [K, 2 * K, n_cns]  # K more each time, all by the 3rd
        for ring in mn.pres_latency_ns.values():
            ring.append(70_000)
        assert all(c["pres_latency_us"]["n"] == 2 and c["pres_latency_us"]["max"] == 70.0
                   for c in status.complete()["cns"].values())
        assert mn_snapshot(mn)["cns"] == status.complete()["cns"]
        mn.t.close()
