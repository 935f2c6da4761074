"""The four POWERLINK nodes as separate processes in network namespaces (raw Ethernet)."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

import epl
from epl.constants import NMTState
from epltools.pcap import read_pcap
from eplcell.cell import Cell, can_use_netns
from tests.helpers import wait_for

pytestmark = pytest.mark.skipif(can_use_netns() is not None,
                                reason=f"needs root and ip netns: {can_use_netns()}")


def all_operational(cell: Cell) -> bool:
    st = cell.statuses()
    return all(s is not None and s["state"] == "OPERATIONAL" for s in st.values())


@pytest.mark.timeout(90)
def test_up_boots_all_cns_and_capture_decodes(tmp_path: Path) -> None:
    pcap = tmp_path / "seg.pcap"
    run = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "eplcell", "up", "--appliances", "powerlink",
                        "--duration", "20", "--capture", str(pcap), "--run-dir", str(run),
                        "--quiet"],
                       capture_output=True, text=True, timeout=80)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads((run / "summary.json").read_text())
    assert {n: s["state"] for n, s in summary.items()} == {
        "mn_panel": "OPERATIONAL", "cn_camera": "OPERATIONAL", "cn_drive": "OPERATIONAL",
        "cn_io": "OPERATIONAL"}
    # boot time from the capture: first frame -> first PRes in OPERATIONAL from each CN
    first = None
    operational_at: dict[int, int] = {}
    n_frames = 0
    with open(pcap, "rb") as f:
        for rec in read_pcap(f):
            n_frames += 1
            first = first or rec.t_ns
            frame = epl.decode(rec.data, ethernet=True)  # every frame must decode
            if isinstance(frame, epl.PRes) and frame.nmt_status == NMTState.OPERATIONAL:
                operational_at.setdefault(frame.src, rec.t_ns)
    assert sorted(operational_at) == [1, 2, 3]
    boot_s = (max(operational_at.values()) - first) / 1e9
    assert boot_s < 3.0, f"CNs OPERATIONAL only after {boot_s:.2f} s"
    assert n_frames > 20 * 1000  # 20 s of cycles with at least SoC+3 PReq/PRes+SoA ... per ms
    if shutil.which("tshark"):
        t = subprocess.run(["tshark", "-r", str(pcap), "-q", "-z", "expert"],
                           capture_output=True, text=True, timeout=120)
        assert "Malformed" not in t.stdout and "Error" not in t.stdout, t.stdout[:2000]


@pytest.mark.timeout(90)
def test_killed_cn_is_dropped_and_rejoins_while_others_cycle(tmp_path: Path) -> None:
    with Cell(str(tmp_path), "raw", 2000) as cell:
        wait_for(lambda: all_operational(cell), 15, "all nodes OPERATIONAL")
        mn_pid = cell.procs["mn_panel"].popen.pid
        cell.kill("cn_drive")
        mn = wait_for(lambda: (s := cell.statuses()["mn_panel"]) and s["cns"]["2"]["lost"] >= 1
                      and s, 15, "the MN to report CN 2 lost")
        io_before = mn["cns"]["3"]["pres_received"]
        assert mn["state"] == "OPERATIONAL"
        log = cell.procs["mn_panel"].log_path.read_text()
        assert "CN 2 lost: loss of PRes" in log
        time.sleep(1.0)
        mn = cell.statuses()["mn_panel"]
        assert mn["cns"]["3"]["pres_received"] > io_before + 100  # the others keep cycling
        assert mn["cns"]["1"]["state"] == "OPERATIONAL"
        cell.spawn("cn_drive")
        wait_for(lambda: cell.statuses()["mn_panel"]["cns"]["2"]["state"] == "OPERATIONAL"
                 and cell.statuses()["cn_drive"]["state"] == "OPERATIONAL", 20,
                 "CN 2 OPERATIONAL again")
        assert cell.procs["mn_panel"].popen.pid == mn_pid
        assert cell.procs["mn_panel"].popen.poll() is None


@pytest.mark.timeout(60)
def test_killed_mn_makes_cns_fall_back(tmp_path: Path) -> None:
    with Cell(str(tmp_path), "raw", 2000) as cell:
        wait_for(lambda: all_operational(cell), 15, "all nodes OPERATIONAL")
        cell.kill("mn_panel")
        for name in ("cn_camera", "cn_drive", "cn_io"):
            wait_for(lambda: cell.statuses()[name]["state"] == "PRE_OPERATIONAL_1", 10,
                     f"{name} to fall back to PRE_OPERATIONAL_1")
            assert cell.statuses()[name]["counters"]["loss_of_soc_signalled"] >= 1


@pytest.mark.timeout(60)
def test_bad_frames_are_counted_and_dropped(tmp_path: Path) -> None:
    from epl.transport.raw import RawTransport

    with Cell(str(tmp_path), "raw", 2000) as cell:
        wait_for(lambda: all_operational(cell), 15, "all nodes OPERATIONAL")
        before = cell.statuses()["mn_panel"]["counters"]
        with cell.segment.inside(3):
            rogue = RawTransport("epl0", 77)
        try:
            bad = [
                (epl.PRes(src=77, nmt_status=0xFD).encode(), 240),  # unknown node
                (bytes([0x07, 240, 3]) + bytes(20), 240),  # unknown MessageType
                (epl.IdentResponse(src=1).encode()[:30], 240),  # truncated ASnd
                (bytes([0x06, 240, 1, 0x42]) + bytes(10), 240),  # unknown ServiceID
            ]
            for _ in range(20):
                for data, dst in bad:
                    rogue.send(data, dst)
                time.sleep(0.01)
        finally:
            rogue.close()
        time.sleep(0.5)
        st = cell.statuses()
        after = st["mn_panel"]["counters"]
        assert after["frames_undecodable"] >= before["frames_undecodable"] + 40
        assert after["frames_unexpected"] >= before["frames_unexpected"] + 20
        assert after["cycles"] > before["cycles"] + 100
        # the cycle went on: every node is (or, after a host stall, is back) OPERATIONAL
        wait_for(lambda: all_operational(cell), 10, "all nodes OPERATIONAL after the injection")
