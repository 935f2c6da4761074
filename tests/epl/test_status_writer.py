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
