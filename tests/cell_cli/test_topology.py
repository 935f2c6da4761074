"""The per-node settings `eplcell up`, `eplcell node` and compose share."""
import subprocess
import sys
from pathlib import Path

from eplcell.topology import START_ORDER, CellOptions, argv, settings


class FakeHost:
    def __init__(self, ipv4, netns, mac):
        self.ipv4, self.netns, self.mac = ipv4, netns, mac


class FakeSegment:
    def host(self, key):
        i = key if isinstance(key, int) else 100 + START_ORDER.index(key)
        return FakeHost(f"192.168.100.{i}" if isinstance(key, int) else f"192.168.101.{i - 100}",
                        f"ns{key}", bytes(6))


def test_loopback_links_every_appliance_to_the_plant_and_the_panel() -> None:
    s = settings(START_ORDER, "udp", None, CellOptions())
    assert s["plant"].zenoh_listen == ["tcp/127.0.0.1:7447"]
    assert all(s[n].zenoh_connect == ["tcp/127.0.0.1:7447"]
               for n in START_ORDER if n not in ("plant", "mn_panel"))
    assert s["mn_panel"].zenoh_connect == []  # the panel talks POWERLINK and Modbus only
    assert s["mn_panel"].modbus_listen == "127.0.0.1:5020" == s["vision_pc"].modbus_connect
    assert s["cn_drive"].udp == "127.0.1.2:3819"


def test_namespaces_use_segment_addresses_and_the_standard_modbus_port() -> None:
    s = settings(START_ORDER, "raw", FakeSegment(), CellOptions())
    assert s["cn_camera"].iface == "epl0" and s["vision_pc"].iface is None
    assert s["cn_io"].zenoh_connect == [s["plant"].zenoh_listen[0]]
    assert s["vision_pc"].modbus_connect == "192.168.100.240:502"


def test_argv_carries_the_options_to_the_right_appliances(tmp_path: Path) -> None:
    opts = CellOptions(cycle_us=2000, seed=7, source="frame", path=2, speed="high")
    s = settings(START_ORDER, "udp", None, opts)
    panel = argv(s["mn_panel"], opts, tmp_path)
    assert panel[:3] == [sys.executable, "-m", "appliances.mn_panel"]
    for flag, value in (("--cycle-us", "2000"), ("--source", "frame"), ("--path", "2"),
                        ("--speed", "high"), ("--modbus-port", "5020")):
        assert panel[panel.index(flag) + 1] == value
    plant = argv(s["plant"], opts, tmp_path)
    assert plant[plant.index("--seed") + 1] == "7" and "--cycle-us" not in plant
    # the POWERLINK-only segment passes no zenoh endpoints (no plant to reach)
    seg = settings(("cn_drive", "mn_panel"), "udp", None, opts)
    assert "--zenoh-connect" not in argv(seg["cn_drive"], opts, tmp_path)


def test_eplcell_node_builds_the_same_command_line(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "eplcell", "node", "cn_drive", "--iface", "eth1",
                        "--zenoh-connect", "tcp/192.0.2.5:7447", "--run-dir", str(tmp_path),
                        "--dry-run"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    words = r.stdout.split()
    assert words[words.index("--iface") + 1] == "eth1"
    assert words[words.index("--zenoh-connect") + 1] == "tcp/192.0.2.5:7447"
    r = subprocess.run([sys.executable, "-m", "eplcell", "node", "toaster"], capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1


def test_tracker_and_events_from_reach_the_camera_and_the_plant(tmp_path: Path) -> None:
    opts = CellOptions(tracker="paper", events_from="/rec/ball.aedat")
    s = settings(START_ORDER, "udp", None, opts)
    cam = argv(s["cn_camera"], opts, tmp_path)
    plant = argv(s["plant"], opts, tmp_path)
    assert cam[cam.index("--tracker-mode") + 1] == "paper"
    assert plant[plant.index("--events-from") + 1] == "/rec/ball.aedat"
    assert "--tracker-mode" not in argv(s["cn_drive"], opts, tmp_path)
    plain = CellOptions()
    assert "--events-from" not in argv(s["plant"], plain, tmp_path)
    assert "--tracker-mode" not in argv(s["cn_camera"], plain, tmp_path)


def test_the_panel_listens_where_its_hmi_is_reached(tmp_path: Path) -> None:
    s = settings(START_ORDER, "udp", None, CellOptions())
    alone = argv(s["mn_panel"], CellOptions(), tmp_path)  # `eplcell node`: its own TCP port
    assert alone[alone.index("--hmi-host") + 1] == "127.0.0.1"
    up = argv(s["mn_panel"], CellOptions(hmi_forwarded=True), tmp_path)  # `eplcell up`
    assert up[up.index("--hmi-host") + 1] == "off"
    assert up[up.index("--hmi-socket") + 1] == str(tmp_path / "hmi.sock")
    seg = settings(START_ORDER, "raw", FakeSegment(), CellOptions(hmi_forwarded=True))
    ns = argv(seg["mn_panel"], CellOptions(hmi_forwarded=True), tmp_path)
    assert ns[ns.index("--hmi-host") + 1] == "192.168.100.240"  # for the segment's hosts too
