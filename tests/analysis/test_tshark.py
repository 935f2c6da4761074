"""Wireshark's dissector as the oracle: it counts the same frames in our synthetic captures,
and a capture tshark itself wrote (pcapng) reads the same as our pcap."""
from __future__ import annotations

import subprocess

import pytest

from epltools.analysis import analyse, synth
from epltools.analysis.link import LINKTYPE_LINUX_SLL

from .conftest import expected
from tests.helpers import needs_tool, require_tools

pytestmark = needs_tool("tshark")


def _count(path, display_filter: str) -> int:
    out = subprocess.run(["tshark", "-n", "-r", str(path), "-Y", display_filter],
                         capture_output=True, text=True, timeout=60, check=True).stdout
    return len(out.splitlines())


def test_tshark_counts_the_same_frames(cell_pcap, timing):
    j = analyse(cell_pcap).to_json()
    want = expected(timing)
    # tshark shows the malformed PRes as a PRes too; we count it as undecodable
    assert _count(cell_pcap, "epl.pres") == want.pres_frames == (
        j["frames_by_type"]["PRes"] + j["undecodable_frames"]["PRes.Size"])
    assert _count(cell_pcap, "epl.soc") == j["frames_by_type"]["SoC"] == j["cycles"]


def test_tshark_decodes_udp_over_sll(tmp_path):
    tm = synth.cell_timing(200, missing=0.05, seed=3)
    path = tmp_path / "sll.pcap"
    synth.write_capture(path, tm, transport="udp", linktype=LINKTYPE_LINUX_SLL)
    j = analyse(path).to_json()
    assert _count(path, "epl.pres") == j["frames_by_type"]["PRes"]
    assert _count(path, "epl.preq") == j["frames_by_type"]["PReq"]
    assert _count(path, "_ws.malformed || _ws.expert") == 0


def test_pcapng_written_by_tshark(tmp_path, cell_pcap):
    require_tools(("editcap", "tshark"))
    ng = tmp_path / "cell.pcapng"
    subprocess.run(["editcap", "-F", "pcapng", cell_pcap, str(ng)], check=True, timeout=60)
    assert ng.read_bytes()[:4] == b"\n\r\r\n"
    a, b = analyse(cell_pcap).to_json(), analyse(ng).to_json()
    assert b["format"] == "pcapng"
    for k in ("file", "format"):
        a.pop(k), b.pop(k)
    assert b == a


def test_live_loopback_capture_by_tshark(tmp_path):
    """POWERLINK/UDP sent on loopback, captured by `tshark -i lo` (pcapng, its defaults)."""
    import os
    import select
    import socket
    import time

    from epl import frames as F

    cycles = 50
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    path = tmp_path / "live.pcapng"
    proc = subprocess.Popen(["tshark", "-i", "lo", "-q", "-f", f"udp and src port {port}",
                             "-w", str(path)], stderr=subprocess.PIPE, text=True)
    try:
        # tshark 3.6+ logs "Capture started" once dumpcap is live; older ones only
        # "Capturing on ...", after which we wait the full deadline
        deadline, seen = time.monotonic() + 10, ""
        while ("Capture started" not in seen and time.monotonic() < deadline
               and proc.poll() is None):
            if select.select([proc.stderr], [], [], 0.5)[0]:
                seen += proc.stderr.readline()
        if "Capturing on" not in seen:
            pytest.skip(f"tshark cannot capture on lo here: {seen.strip()[-200:]}")
        time.sleep(0.3)
        to = ("127.0.0.1", 3819)
        for _ in range(cycles):
            for fr in (F.SoC(net_time=time.time_ns()), F.PReq(1), F.PRes(1, nmt_status=0xFD),
                       F.SoA(nmt_status=0xFD)):
                sock.sendto(F.encode(fr).ljust(46, b"\0"), to)
            time.sleep(0.001)
        time.sleep(0.5)
    finally:
        sock.close()
        if proc.poll() is None:
            proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, 9)
            proc.wait(timeout=5)
    assert path.read_bytes()[:4] == b"\n\r\r\n"
    j = analyse(path).to_json()
    assert j["format"] == "pcapng"
    assert j["frames_by_type"] == {"SoC": cycles, "PReq": cycles, "PRes": cycles, "SoA": cycles}
    assert j["nodes"]["1"]["missed_pres"] == 0
    assert j["nodes"]["1"]["final_state"] == "OPERATIONAL"
