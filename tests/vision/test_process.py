"""`python -m appliances.vision_pc` end to end: plant frames on zenoh -> pipeline -> the panel's
server; an HMI change reaches the pipeline at the next frame; bad arguments fail cleanly."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import numpy as np
import pytest

from appliances.common import bus
from appliances.common.bus import Key
from appliances.common.modbus_map import BlobStatus
from appliances.mn_panel.modbus_server import VisionModbusServer
from epl.clock import now_ns
from tests.helpers import free_port

from .conftest import plant_run, truth_at


@pytest.mark.timeout(60)
def test_vision_pc_process_end_to_end(server: VisionModbusServer, tmp_path) -> None:
    frames, truth = plant_run("line_x", "medium", 1.0)
    ep = f"tcp/127.0.0.1:{free_port()}"
    session = bus.open_session(listen=[ep])
    status = tmp_path / "vision_pc.status.json"
    proc = subprocess.Popen([sys.executable, "-m", "appliances.vision_pc", "--connect", ep,
                             "--modbus-port", str(server.port), "--status-file", str(status),
                             "--duration", "20"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    pub = bus.BusPublisher(session, Key.FRAMES)
    try:
        # frames replayed at 64 Hz, each stamped with its publication time
        deadline = time.monotonic() + 30
        i = 0
        while server.stats.updates < 40 and time.monotonic() < deadline:
            meta, img = frames[i % len(frames)]
            m = meta.copy()
            m["index"] = i
            pub.put([m, img], t_data_ns=now_ns())
            i += 1
            time.sleep(1 / 64)
            if i == 20:
                server.set_parameters(thresh_low=254, thresh_high=255)  # the HMI: nothing passes
        assert server.stats.updates >= 40, proc.stdout.read1().decode() if proc.poll() else "no updates"
        fix = server.latest_position()
        assert fix is not None and fix.status is BlobStatus.NO_BLOB and math.isnan(fix.x_mm)
        # restore and check the accuracy of what the panel received
        server.set_parameters(thresh_low=150)
        errs = []
        for _ in range(20):
            meta, img = frames[i % len(frames)]
            m = meta.copy()
            m["index"] = i
            t_mid = (int(meta["t_start_ns"][0]) + int(meta["t_end_ns"][0])) / 2
            stamp = now_ns()
            pub.put([m, img], t_data_ns=stamp)
            i += 1
            time.sleep(1 / 64)
            f = server.latest_position()
            if f is not None and f.status is BlobStatus.OK and f.frame_ts_ns == stamp:
                x, y, _ = truth_at(truth, t_mid)
                errs.append(math.hypot(f.x_mm - x, f.y_mm - y))
        assert len(errs) >= 5 and np.median(errs) < 0.5, errs
        assert server.stats.max_clients == 1 and server.stats.exceptions == {}
        snap = json.loads(status.read_text())
        assert snap["frames"] > 40 and snap["status"]["NO_BLOB"] > 0 and snap["param_updates"] >= 1
        assert 0 < snap["proc_ms_p50"] < 50  # the pipeline's time over the newest frames
    finally:
        proc.terminate()
        out = proc.communicate(timeout=10)[0].decode()
        pub.close()
        session.close()
    final = json.loads(out.strip().splitlines()[-1])
    assert final["link"]["exchanges"] > 40 and final["bad_frames"] == 0


def test_bad_argument_is_one_line() -> None:
    p = subprocess.run([sys.executable, "-m", "appliances.vision_pc", "--modbus-port", "0"],
                       capture_output=True, text=True, timeout=20)
    assert p.returncode == 2 and "Invalid value for '--modbus-port'" in p.stderr
    p = subprocess.run([sys.executable, "-m", "appliances.vision_pc", "--connect", "nonsense"],
                       capture_output=True, text=True, timeout=20)
    assert p.returncode == 2 and "not a zenoh endpoint" in p.stderr
