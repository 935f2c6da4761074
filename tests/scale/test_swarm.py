"""The CN swarm: N bare CNs in one process, each with its own node ID, interface and MAC, boot
under the bare MN through NMT and SDO, answer their PReqs, and fall back when the SoC is lost;
over raw Ethernet in namespaces (one veth per CN into the bridge) and over POWERLINK/UDP."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from epltools import netns
from epltools.swarm import SwarmSegment, parse_nodes
from tests.helpers import child_env, read_json, stop_process, wait_for

#: a mix: the cell's three CNs (their appliances' process data) and two the cell does not know
NODES = (1, 2, 3, 17, 110)
CYCLE_US = "5000"  # lax: the machine is shared; the timing is the benchmark's business
needs_netns = pytest.mark.skipif(netns.netns_unavailable_reason() is not None,
                                 reason=f"{netns.netns_unavailable_reason()}")


def test_parse_nodes() -> None:
    assert parse_nodes("1-3,17, 110") == (1, 2, 3, 17, 110)
    assert parse_nodes("239") == (239,)
    for bad, what in (("0", "1..239"), ("240", "1..239"), ("1,1", "distinct"),
                      ("5-3", "empty range"), ("a", "not a node ID"), ("", "no node IDs"),
                      ("1-300", "1..239")):
        with pytest.raises(ValueError, match=what):
            parse_nodes(bad)


def _mn_argv(nodes: tuple[int, ...], status: Path, *transport: str) -> list[str]:
    return [sys.executable, "-m", "epltools.bare_node", "mn", "--cns", ",".join(map(str, nodes)),
            "--cycle-us", CYCLE_US, "--status-file", str(status), "--log-level", "warning",
            *transport]


def _swarm_argv(nodes: tuple[int, ...], status: Path, *transport: str) -> list[str]:
    return [sys.executable, "-m", "epltools.swarm", "--nodes", ",".join(map(str, nodes)),
            "--cycle-us", CYCLE_US, "--status-file", str(status), *transport]


def _all_operational(mn_status: Path, swarm_status: Path) -> bool:
    mn, sw = read_json(mn_status), read_json(swarm_status)
    return (mn.get("state") == "OPERATIONAL"
            and {n: v["state"] for n, v in mn["cns"].items()}
            == {str(n): "OPERATIONAL" for n in NODES}
            and sw.get("states") == {"OPERATIONAL": len(NODES)})


def _check_each_answers(mn_status: Path, swarm_status: Path) -> None:
    """Every CN answers its PReqs: the MN's count of PRes from each grows, and the swarm's CN
    sent them."""
    before = read_json(mn_status)["cns"]
    wait_for(lambda: all(read_json(mn_status)["cns"][str(n)]["pres_received"]
                         > before[str(n)]["pres_received"] + 50 for n in NODES), 30,
             "50 more PRes from every CN")
    sw = read_json(swarm_status)
    assert sw["count"] == len(NODES) and sw["pid"] > 0
    for n in NODES:
        row = sw["nodes"][str(n)]
        assert row["pres_sent"] > 50 and row["asnd_sent"] >= 2  # IdentResponse, SDO answers
        assert row["preop1_ns"] and row["operational_ns"] >= row["preop1_ns"]
    assert sw["boot_s"] is not None and sw["boot_s"] > 0


@needs_netns
def test_swarm_segment_gives_each_cn_its_veth_and_mac() -> None:
    with SwarmSegment(swarm=NODES, prefix="epltest") as seg:
        assert seg.host(17).netns == seg.swarm_netns == seg.host(110).netns
        assert seg.host(17).ifname == "cn17" and seg.host(240).netns != seg.swarm_netns
        out = subprocess.run(["ip", "-n", seg.swarm_netns, "-o", "link", "show"],
                             capture_output=True, text=True, check=True).stdout
        for n in NODES:
            line = next(li for li in out.splitlines() if f" cn{n}@" in li)
            assert f"link/ether 02:45:50:4c:00:{n:02x}" in line and "state UP" in line
        ports = subprocess.run(["ip", "-n", seg.bridge_netns, "-o", "link", "show", "master",
                                "br0"], capture_output=True, text=True, check=True).stdout
        assert {f"n{n}" for n in (*NODES, 240)} <= {li.split(":")[1].strip().split("@")[0]
                                                   for li in ports.splitlines()}
        name = seg.swarm_netns
    assert name not in netns._netns_names()  # removed with the segment


@needs_netns
@pytest.mark.timeout(150)
def test_swarm_boots_under_the_bare_mn_over_raw_ethernet(tmp_path: Path) -> None:
    mn_status, sw_status = tmp_path / "mn.json", tmp_path / "swarm.json"
    with SwarmSegment(swarm=NODES, prefix="epltest") as seg:
        with open(tmp_path / "swarm.log", "w") as log:
            seg.popen(NODES[0], _swarm_argv(NODES, sw_status, "--transport", "raw"),
                      stdout=log, stderr=subprocess.STDOUT, env=child_env())
        with open(tmp_path / "mn.log", "w") as log:
            mn = seg.popen(240, _mn_argv(NODES, mn_status, "--transport", "raw", "--iface",
                                         "epl0"), stdout=log, stderr=subprocess.STDOUT,
                           env=child_env())
        wait_for(lambda: _all_operational(mn_status, sw_status), 90,
                 "the MN and all swarm CNs OPERATIONAL")
        _check_each_answers(mn_status, sw_status)
        # each CN is a device of its own on the bridge: its MAC learned on its own port
        fdb = subprocess.run(["bridge", "-n", seg.bridge_netns, "fdb", "show", "br", "br0"],
                             capture_output=True, text=True, check=True).stdout
        for n in NODES:
            assert f"02:45:50:4c:00:{n:02x} dev n{n} master br0" in fdb, fdb
        # the MN goes: every CN loses the SoC and falls back (the swarm's watchdog sweep)
        resets = {n: r["resets"] for n, r in read_json(sw_status)["nodes"].items()}
        os.killpg(mn.pid, 15)
        mn.wait(10)
        wait_for(lambda: read_json(sw_status)["states"] == {"PRE_OPERATIONAL_1": len(NODES)},
                 30, "every swarm CN back in PRE_OPERATIONAL_1")
        sw = read_json(sw_status)
        # each by its SoC watchdog, unless the MN had reset it just before it went (a CN lost
        # on a loaded host boots again from NOT_ACTIVE to PRE_OPERATIONAL_1, then hears
        # nothing more: no isochronous state, no watchdog)
        for n, r in sw["nodes"].items():
            assert r["loss_of_soc_signalled"] >= 1 or r["resets"] > resets[n], (n, r, resets[n])
    assert "Traceback" not in (tmp_path / "swarm.log").read_text()


@pytest.mark.timeout(150)
def test_swarm_boots_under_the_bare_mn_over_udp(tmp_path: Path) -> None:
    base = f"127.{150 + os.getpid() % 50}.{os.getpid() // 50 % 250 + 1}.0"
    udp = ("--transport", "udp", "--udp-base", base)
    mn_status, sw_status = tmp_path / "mn.json", tmp_path / "swarm.json"
    with open(tmp_path / "swarm.log", "w") as log:
        swarm = subprocess.Popen(_swarm_argv(NODES, sw_status, *udp), stdout=log,
                                 stderr=subprocess.STDOUT, env=child_env())
    with open(tmp_path / "mn.log", "w") as log:
        mn = subprocess.Popen(_mn_argv(NODES, mn_status, *udp), stdout=log,
                              stderr=subprocess.STDOUT, env=child_env())
    try:
        wait_for(lambda: _all_operational(mn_status, sw_status), 90,
                 "the MN and all swarm CNs OPERATIONAL")
        _check_each_answers(mn_status, sw_status)
    finally:
        stop_process(mn)
        stop_process(swarm)
    assert swarm.returncode == 0  # SIGTERM ends it cleanly
    assert json.loads(sw_status.read_text())["count"] == len(NODES)


def test_swarm_bad_arguments_are_one_line() -> None:
    for args, what in ((["--nodes", "0"], "1..239"), (["--nodes", "1,2", "--iface", "eth0"],
                                                      "{n}")):
        r = subprocess.run([sys.executable, "-m", "epltools.swarm", *args],
                           capture_output=True, text=True, timeout=30, env=child_env(),
                           check=False)
        assert r.returncode == 2 and what in r.stderr and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_swarm_without_its_interfaces_is_one_line() -> None:
    r = subprocess.run([sys.executable, "-m", "epltools.swarm", "--nodes", "1-3", "--iface",
                        "nosuch{n}", "--duration", "1"], capture_output=True, text=True,
                       timeout=30, env=child_env(), check=False)
    assert r.returncode == 1 and "cannot open the swarm's ports" in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
