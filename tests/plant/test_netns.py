"""zenoh across two network namespaces: the plant in one, a subscriber in the other, joined by a
veth pair with explicit endpoints (no multicast); the event stream arrives without a gap."""
from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import sys
import textwrap

import pytest

from tests.helpers import stop_process

pytestmark = pytest.mark.netns

SUBSCRIBER = textwrap.dedent("""
    import json, sys, time
    from appliances.common import bus
    s = bus.open_session(listen=[], connect=[sys.argv[1]])
    sub = bus.BusSubscriber(s, bus.Key.EVENTS, maxsize=100000)
    deadline = time.monotonic() + 25
    while sub.stats.received == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(float(sys.argv[2]))
    st = sub.stats
    print(json.dumps({"received": st.received, "gaps": st.gaps, "reorders": st.reorders,
                      "malformed": st.malformed, "overflow": st.overflow,
                      "events": sum(len(m["events"]) for m in sub.drain())}))
    s.close()
""")


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@pytest.fixture
def two_namespaces():
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2")
    tag = secrets.token_hex(3)
    a, b = f"eplp-{tag}-a", f"eplp-{tag}-b"
    va, vb = f"eplp{tag}a", f"eplp{tag}b"
    net = f"10.{200 + secrets.randbelow(50)}.{secrets.randbelow(250)}"
    made: list[str] = []
    try:
        for ns in (a, b):
            _ip("netns", "add", ns)
            made.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        _ip("link", "add", va, "netns", a, "type", "veth", "peer", "name", vb, "netns", b)
        _ip("-n", a, "addr", "add", f"{net}.1/30", "dev", va)
        _ip("-n", b, "addr", "add", f"{net}.2/30", "dev", vb)
        _ip("-n", a, "link", "set", va, "up")
        _ip("-n", b, "link", "set", vb, "up")
        yield a, b, f"{net}.1"
    except subprocess.CalledProcessError as e:
        pytest.skip(f"cannot make namespaces: {e.stderr.decode().strip()}")
    finally:
        for ns in made:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)


@pytest.mark.timeout(90)
def test_event_stream_crosses_namespaces_without_gaps(two_namespaces) -> None:
    ns_plant, ns_sub, addr = two_namespaces
    ep = f"tcp/{addr}:7447"
    env = {**os.environ, "PYTHONPATH": os.getcwd()}
    plant = subprocess.Popen(["ip", "netns", "exec", ns_plant, sys.executable, "-m", "appliances.plant",
                              "--listen", ep, "--no-frames", "--duration", "60"],
                             env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        r = subprocess.run(["ip", "netns", "exec", ns_sub, sys.executable, "-c", SUBSCRIBER, ep, "3"],
                           env=env, capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        st = json.loads(r.stdout.strip().splitlines()[-1])
        assert st["received"] > 2000, st  # ≈ 1000 batches per second for ≥ 3 s
        assert st["gaps"] == 0 and st["reorders"] == 0 and st["malformed"] == 0, st
        assert st["events"] > 0
    finally:
        stop_process(plant)
