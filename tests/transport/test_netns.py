"""The netns test segment: what it builds, that it runs code inside, and that it never leaks."""
from __future__ import annotations

import json
import multiprocessing
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from epltools import netns
from epltools.netns import Segment, cleanup_stale

pytestmark = pytest.mark.netns
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True)
def _need_netns():
    reason = netns.netns_unavailable_reason()
    if reason:
        pytest.skip(reason)


def ours(run_id: str) -> list[str]:
    return [n for n in os.listdir(netns.NETNS_DIR) if n.startswith(run_id)]


def ip_json(ns: str, *args: str):
    out = subprocess.run(["ip", "-n", ns, "-j", *args], check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


def host_network() -> tuple:
    """The host namespace's links, addresses and routes (which a segment must not change)."""

    def show(*args: str):
        out = subprocess.run(["ip", "-j", *args], check=True, capture_output=True, text=True)
        return json.loads(out.stdout)

    links = sorted(link["ifname"] for link in show("link"))
    addrs = sorted((a["ifname"], i["local"]) for a in show("addr") for i in a["addr_info"])
    routes = sorted(r.get("dst", "") for r in show("route"))
    return links, addrs, routes


@pytest.mark.parametrize("segment", [{"nodes": (240, 1), "hosts": ("vision_pc",)}], indirect=True)
def test_segment_layout_follows_the_scheme(segment):
    assert set(ours(segment.run_id)) == {
        segment.bridge_netns, *(h.netns for h in segment.hosts.values())
    }
    for key, mac, ip in [
        (240, "02:45:50:4c:00:f0", "192.168.100.240"),
        (1, "02:45:50:4c:00:01", "192.168.100.1"),
        ("vision_pc", "02:45:50:4c:01:01", "192.168.101.1"),
    ]:
        (link,) = ip_json(segment.netns_name(key), "addr", "show", "epl0")
        assert link["address"] == mac and "UP" in link["flags"]
        assert [(a["local"], a["prefixlen"]) for a in link["addr_info"]] == [(ip, 23)]
        (lo,) = ip_json(segment.netns_name(key), "link", "show", "lo")
        assert "UP" in lo["flags"]
    ports = ip_json(segment.bridge_netns, "link", "show", "master", "br0")
    assert sorted(p["ifname"] for p in ports) == ["h1", "n1", "n240"]


@pytest.mark.parametrize("segment", [{"nodes": (240, 1)}], indirect=True)
def test_ipv4_crosses_the_segment_and_not_the_host(segment):
    host_ns = os.readlink("/proc/thread-self/ns/net")
    with segment.inside(240):
        server = socket.create_server(("192.168.100.240", 0))
    assert os.readlink("/proc/thread-self/ns/net") == host_ns
    port = server.getsockname()[1]
    with server:
        with segment.inside(1):
            client = socket.create_connection(("192.168.100.240", port), timeout=5)
        with client:
            conn, (peer, _) = server.accept()
            with conn:
                client.sendall(b"modbus?")
                assert conn.recv(16) == b"modbus?" and peer == "192.168.100.1"


def test_names_are_unique_and_the_host_namespace_is_untouched():
    before = host_network()
    with Segment(nodes=(240, 1), prefix="epltuniq") as a, Segment(
        nodes=(240, 1), prefix="epltuniq"
    ) as b:
        assert a.run_id != b.run_id
        assert ours(a.run_id) and ours(b.run_id)
        assert host_network() == before
    assert host_network() == before
    assert not ours(a.run_id) and not ours(b.run_id)


def test_removed_after_an_exception_and_processes_stopped():
    with pytest.raises(RuntimeError, match="boom"):
        with Segment(nodes=(1,), prefix="epltexc") as seg:
            run_id = seg.run_id
            sleeper = seg.popen(1, ["sleep", "60"])
            assert ours(run_id)
            raise RuntimeError("boom")
    assert not ours(run_id)
    assert sleeper.poll() is not None


@pytest.mark.parametrize("segment", [{"nodes": (240, 1)}], indirect=True)
def test_popen_and_call_run_inside_the_node(segment):
    out = segment.popen(
        1, ["cat", "/sys/class/net/epl0/address"], stdout=subprocess.PIPE, text=True
    ).communicate(timeout=10)[0]
    assert out.strip() == "02:45:50:4c:00:01"
    assert segment.call(240, socket.if_nameindex)[-1][1] == "epl0"
    with pytest.raises(FileNotFoundError):
        segment.call(1, open, "/nonexistent")


@pytest.mark.parametrize("segment", [{"nodes": (1,)}], indirect=True)
def test_a_forked_child_killed_by_sigterm_does_not_remove_its_parents_segment(segment):
    # wait until the child runs: CPython drops a signal that arrives during fork itself
    ready = multiprocessing.get_context("fork").Event()
    child = segment.process(1, _ready_then_sleep, ready)
    assert ready.wait(10)
    child.terminate()
    child.join(5)
    assert child.exitcode == -signal.SIGTERM
    assert len(ours(segment.run_id)) == 2


def _ready_then_sleep(ready) -> None:
    ready.set()
    time.sleep(30)


USER = textwrap.dedent(
    """
    import sys, time
    from epltools.netns import Segment
    with Segment(nodes=(240, 1), prefix=sys.argv[1]) as seg:
        sleeper = seg.popen(1, ["sleep", "60"])
        print(seg.run_id, sleeper.pid, flush=True)
        time.sleep(60)
    """
)


def gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[1][0] == "Z"
    except FileNotFoundError:
        return True


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_removed_when_the_user_process_is_signalled(signum):
    # default dispositions in the user's process: under nohup (or any parent that ignores
    # SIGHUP) an ignored SIGHUP is inherited, and a program rightly keeps ignoring it; a shell
    # without job control starts its background jobs with SIGINT ignored, and Python then
    # installs no KeyboardInterrupt handler
    def default_dispositions() -> None:
        signal.signal(signal.SIGHUP, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    user = subprocess.Popen(
        [sys.executable, "-c", USER, "epltsig"], cwd=ROOT, stdout=subprocess.PIPE, text=True,
        preexec_fn=default_dispositions,
    )
    try:
        run_id, sleeper = user.stdout.readline().split()
        assert len(ours(run_id)) == 3
        user.send_signal(signum)
        user.wait(20)
    finally:
        if user.poll() is None:
            user.kill()
            user.wait()
    assert user.returncode in (-signum, 1)  # SIGINT: KeyboardInterrupt, exit status 1
    assert not ours(run_id)
    deadline = time.monotonic() + 5
    while not gone(int(sleeper)) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert gone(int(sleeper)), "a process started in the segment survived it"


def test_sigkill_leftovers_are_removed_by_cleanup_stale():
    user = subprocess.Popen(
        [sys.executable, "-c", USER, "epltkill"], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    run_id, sleeper = user.stdout.readline().split()
    user.kill()
    user.wait(10)
    assert len(ours(run_id)) == 3  # SIGKILL cannot be caught: left behind
    with Segment(nodes=(1,), prefix="epltkill") as live:
        assert not ours(run_id), "opening a segment removes a dead process's leftovers"
        assert cleanup_stale("epltkill") == []  # and a live one's are left alone
        assert ours(live.run_id)
    assert gone(int(sleeper))


def test_unavailable_without_root(monkeypatch):
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    assert "root" in netns.netns_unavailable_reason.__wrapped__()
