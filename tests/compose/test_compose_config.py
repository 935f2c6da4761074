"""The compose file, the entry point and the health check, without a Docker engine.

`docker-compose config` (or `docker compose config`) must accept the file and resolve it as
designed; the entry point must turn EPLCELL_* variables into the node options `eplcell up`
gives (run for real with a `python` on PATH that echoes its argv); the health check must say
healthy only for OPERATIONAL, on status files a real node wrote.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers import install_hint, pip_hint

REPO = Path(__file__).resolve().parents[2]
ENTRYPOINT = REPO / "docker" / "entrypoint.sh"
HEALTHCHECK = REPO / "docker" / "healthcheck.py"
NODES = {"mn_panel": 240, "cn_camera": 1, "cn_drive": 2, "cn_io": 3}


def _compose_config(env: dict[str, str]) -> dict:
    if shutil.which("docker-compose"):
        cmd = ["docker-compose"]
    elif shutil.which("docker") and subprocess.run(["docker", "compose", "version"],
                                                   capture_output=True).returncode == 0:
        cmd = ["docker", "compose"]
    else:
        pytest.skip("neither docker-compose nor `docker compose` is installed: "
                    + install_hint("docker-compose"))
    out = subprocess.run([*cmd, "-f", str(REPO / "docker-compose.yml"), "config"],
                         capture_output=True, text=True, timeout=60, env=dict(os.environ, **env))
    assert out.returncode == 0, out.stderr
    yaml = pytest.importorskip("yaml", reason="PyYAML is not installed: " + pip_hint())
    return yaml.safe_load(out.stdout)


@pytest.fixture(scope="module")
def config() -> dict:
    return _compose_config({"EPLCELL_CYCLE_US": "2000", "EPLCELL_DURATION": "7"})


def test_config_valid_and_one_service_per_appliance(config):
    services = config["services"]
    assert set(services) == {*NODES, "capture"}
    images = {s["image"] for s in services.values()}
    assert len(images) == 1, "one image for all appliances"
    for name in NODES:
        svc = services[name]
        assert svc["command"] == [name]
        assert list(svc["networks"]) == ["powerlink"]
        assert svc["cap_drop"] == ["ALL"] and svc["cap_add"] == ["NET_RAW"]
        assert svc["environment"]["EPLCELL_CYCLE_US"] == "2000"
        assert svc["environment"]["EPLCELL_DURATION"] == "7"
        assert svc["build"]["args"]["BASE"] == "python:3.11-slim"
    assert set(services["mn_panel"]["depends_on"]) == {"cn_camera", "cn_drive", "cn_io"}
    cap = services["capture"]
    assert cap["network_mode"] == "service:mn_panel" and "networks" not in cap
    assert "NET_ADMIN" not in json.dumps(config), "no service needs NET_ADMIN"
    assert cap["volumes"], "captures go to a mounted folder"
    net = config["networks"]["powerlink"]
    assert net["driver"] == "bridge" and net["internal"] is True


def test_base_image_is_a_build_arg():
    cfg = _compose_config({"EPLCELL_BASE": "eplcell-base:test", "EPLCELL_PIP_NO_INDEX": "1"})
    args = cfg["services"]["cn_io"]["build"]["args"]
    assert args == {"BASE": "eplcell-base:test", "PIP_NO_INDEX": "1"}
    assert "ARG BASE=python:3.11-slim" in (REPO / "Dockerfile").read_text()


# -- entry point ----------------------------------------------------------------------------------
def _entry(tmp_path: Path, *args: str, **env: str) -> subprocess.CompletedProcess:
    fake = tmp_path / "bin"
    fake.mkdir(exist_ok=True)
    (fake / "python").write_text('#!/bin/sh\nprintf "%s\\n" "$@"\n')
    (fake / "python").chmod(0o755)
    full = {"PATH": f"{fake}:/usr/bin:/bin", "EPLCELL_STATUS": str(tmp_path / "st.json"), **env}
    return subprocess.run(["sh", str(ENTRYPOINT), *args], capture_output=True, text=True,
                          env=full, timeout=10)


@pytest.mark.parametrize("name", sorted(NODES))
def test_entrypoint_runs_the_appliance_like_eplcell_up(tmp_path, name):
    (tmp_path / "st.json").write_text("{}")  # a previous run's status must go
    out = _entry(tmp_path, name, "--cpu", "1", EPLCELL_CYCLE_US="2000", EPLCELL_DURATION="10")
    assert out.returncode == 0, out.stderr
    argv = out.stdout.split("\n")[:-1]
    assert argv[:2] == ["-m", f"appliances.{name}"]
    joined = " ".join(argv)
    assert "--transport raw --iface eth0 --cycle-us 2000" in joined
    assert f"--status-file {tmp_path / 'st.json'}" in joined
    # the CNs outlive the MN by 2 s so the cell ends with the MN
    assert f"--duration {12 if name != 'mn_panel' else 10}" in joined
    assert argv[-2:] == ["--cpu", "1"], "options after the name come last and win"
    assert not (tmp_path / "st.json").exists()


def test_entrypoint_options_and_bad_values(tmp_path):
    out = _entry(tmp_path, "mn_panel", EPLCELL_RT="1", EPLCELL_PRES_TIMEOUT_US="600",
                 EPLCELL_LOSS_THRESHOLD="15")
    assert out.returncode == 0
    assert {"--rt", "--pres-timeout-us", "600", "--loss-threshold", "15"} <= set(out.stdout.split())
    out = _entry(tmp_path, "cn_io", EPLCELL_PRES_TIMEOUT_US="600")
    assert "--pres-timeout-us" not in out.stdout, "a CN has no PRes timeout option"
    bad = _entry(tmp_path, "cn_io", EPLCELL_RT="maybe")
    assert bad.returncode == 2 and "EPLCELL_RT must be 0 or 1" in bad.stderr
    assert _entry(tmp_path).returncode == 2
    capture = _entry(tmp_path, "capture", "--iface", "eth1")
    assert capture.stdout.split()[0].endswith("capture.py")


# -- health check ---------------------------------------------------------------------------------
def _health(path: Path, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(HEALTHCHECK)], capture_output=True, text=True,
                          timeout=10, env=dict(os.environ, EPLCELL_STATUS=str(path), **env))


def _lonely_cn_status(tmp_path: Path, nid: int) -> Path:
    """The status file a real CN writes (UDP on loopback, a node ID no other test uses, no MN:
    it never leaves NOT_ACTIVE), after a short run."""
    path = tmp_path / f"cn{nid}.json"
    subprocess.run([sys.executable, "-m", "epltools.bare_node", "cn", "--transport", "udp", "--duration",
                    "0.5", "--status-file", str(path), "--log-level", "warning", "--node-id",
                    str(nid), "--members", f"240,{nid}"],
                   check=True, timeout=60, cwd=REPO, capture_output=True)
    return path


def test_healthcheck_verdicts(tmp_path):
    missing = _health(tmp_path / "none.json")
    assert missing.returncode == 1 and "no status yet" in missing.stdout
    cn = _lonely_cn_status(tmp_path, 201)
    st = json.loads(cn.read_text())
    assert st["role"] == "cn" and st["state"] != "OPERATIONAL"  # alone: no MN, never operational
    assert _health(cn).returncode == 1
    st["state"] = "OPERATIONAL"
    cn.write_text(json.dumps(st))
    ok = _health(cn)
    assert ok.returncode == 0 and "node 201 OPERATIONAL" in ok.stdout
    os.utime(cn, (time.time() - 60, time.time() - 60))
    stale = _health(cn)
    assert stale.returncode == 1 and "stale" in stale.stdout
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert _health(bad).returncode == 1


def test_healthcheck_mn_needs_every_cn_operational(tmp_path):
    path = tmp_path / "mn.json"
    status = {"node": 240, "role": "mn", "state": "OPERATIONAL", "counters": {"cycles": 10},
              "cns": {"1": {"state": "OPERATIONAL"}, "2": {"state": "PRE_OPERATIONAL_1"}}}
    path.write_text(json.dumps(status))
    r = _health(path)
    assert r.returncode == 1 and "CN2=PRE_OPERATIONAL_1" in r.stdout
    status["cns"]["2"]["state"] = "OPERATIONAL"
    path.write_text(json.dumps(status))
    assert _health(path).returncode == 0
