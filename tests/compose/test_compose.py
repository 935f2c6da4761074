"""`docker compose up` the cell, for real: a Docker engine of the test's own (tests/compose/dockerd.py)
builds the project's image offline on a Debian base, compose brings the cell up, every node
must report OPERATIONAL through its health check, the capture must decode in tshark, and
`compose down` must leave no container, network or namespace behind.

Skips only when Docker cannot start at all (not root, dockerd not installed or refusing to run).
Cold (no cache): debootstrap, wheels and the image's dependency layer take a few minutes; warm
runs reuse them from /var/cache/eplcell-test.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from epltools.pcap import read_pcap
from tests.compose.dockerd import CACHE_DIR, Dockerd, DockerUnavailable, run
from tests.helpers import install_hint, require_tools

REPO = Path(__file__).resolve().parents[2]
CONTEXT_PATHS = ("Dockerfile", ".dockerignore", "docker-compose.yml", "pyproject.toml",
                 "README.md", "epl", "epltools", "appliances", "eplcell", "docker")
NODES = ("mn_panel", "cn_camera", "cn_drive", "cn_io")
SERVICES = (*NODES, "capture")
IMAGE = "eplcell:test"
#: 5 ms: the test is about the containers, not timing; the 2 shared cores hold 5 ms cleanly
CYCLE_US = 5000
#: the image's Python (Debian bookworm's), which the dependency wheels are fetched for
IMAGE_PY = (3, 11)
IMAGE_GLIBC = 36
HEALTHY_WITHIN_S = 180
CAPTURE_OWNER = 4242  # a user's folder: the pcap must end up theirs


def _phase(timings: dict[str, float], name: str, t0: float) -> float:
    now = time.monotonic()
    timings[name] = round(now - t0, 1)
    return now


def compose_command(d: Dockerd) -> list[str]:
    """`docker compose` (v2 plugin) if the client has it, else docker-compose (v1)."""
    if run([d.docker, "compose", "version"], timeout=20, env=d.env, check=False).returncode == 0:
        return [d.docker, "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    pytest.skip("neither `docker compose` nor docker-compose is installed: "
                + install_hint("docker-compose"))


def dependency_wheels(log: Path) -> Path:
    """Wheels of the project's dependencies for the image's Python (cached by pyproject)."""
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    reqs = [*deps, "setuptools>=68", "wheel"]
    key = hashlib.sha256("\n".join([*reqs, repr(IMAGE_PY)]).encode()).hexdigest()[:12]
    out = CACHE_DIR / f"wheels-{key}"
    if out.is_dir():
        return out
    tmp = Path(str(out) + f".tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    # the image's tags, whatever the host's Python: CPython 3.11 on glibc 2.36 (bookworm)
    abis = [f"--abi={a}" for a in ("cp%d%d" % IMAGE_PY, "abi3", "none")]
    platforms = [f"--platform=manylinux_2_{g}_x86_64" for g in range(17, IMAGE_GLIBC + 1)]
    platforms += ["--platform=manylinux2014_x86_64", "--platform=manylinux2010_x86_64",
                  "--platform=manylinux1_x86_64", "--platform=any"]
    try:
        run([sys.executable, "-m", "pip", "download", "-q", "-d", str(tmp), "--only-binary=:all:",
             "--python-version", "%d.%d" % IMAGE_PY, "--implementation", "cp", *abis,
             *platforms, *reqs], timeout=600, log=log)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    os.replace(tmp, out)
    return out


def build_context(tmp: Path, wheels: Path) -> Path:
    ctx = tmp / "ctx"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.pcap", "*.whl")
    for name in CONTEXT_PATHS:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, ctx / name, ignore=ignore)
        else:
            ctx.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, ctx / name)
    for whl in wheels.glob("*.whl"):
        shutil.copy2(whl, ctx / "docker" / "wheels" / whl.name)
    return ctx


def inspect_states(d: Dockerd, project: str) -> dict[str, tuple[str, str]]:
    """service -> (container state, health) for the project's containers."""
    ids = d("ps", "-aq", "--filter", f"label=com.docker.compose.project={project}").split()
    if not ids:
        return {}
    fmt = ('{{index .Config.Labels "com.docker.compose.service"}} {{.State.Status}} '
           '{{if .State.Health}}{{.State.Health.Status}}{{else}}none{{end}}')
    out = {}
    for line in d("inspect", "-f", fmt, *ids).splitlines():
        svc, state, health = line.split()
        out[svc] = (state, health)
    return out


def healthy_output(d: Dockerd, project: str, service: str) -> str:
    """What the service's last passing health check printed (Docker keeps the last 5)."""
    ids = d("ps", "-q", "--filter", f"label=com.docker.compose.project={project}",
            "--filter", f"label=com.docker.compose.service={service}").split()
    health = json.loads(d("inspect", "-f", "{{json .State.Health}}", *ids)) or {}
    passed = [e["Output"].strip() for e in health.get("Log") or [] if e.get("ExitCode") == 0]
    return passed[-1] if passed else f"no passing check in {health}"


def last_check(d: Dockerd, project: str, service: str) -> str:
    """The service's last health check: exit code and output (why it is not healthy)."""
    ids = d("ps", "-q", "--filter", f"label=com.docker.compose.project={project}",
            "--filter", f"label=com.docker.compose.service={service}").split()
    health = json.loads(d("inspect", "-f", "{{json .State.Health}}", *ids)) or {}
    log = health.get("Log") or []
    if not log:
        return f"{service}: no health check ran"
    e = log[-1]
    return f"{service}: exit {e.get('ExitCode')}: {(e.get('Output') or '').strip()[-400:]}"


def tshark(pcap: Path, *args: str) -> list[str]:
    out = subprocess.run(["tshark", "-n", "-r", str(pcap), *args], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return [line for line in out.stdout.splitlines() if line.strip()]


@pytest.fixture
def dockerd(tmp_path: Path):
    # the base image is debootstrapped (cached afterwards)
    require_tools("debootstrap", ("nsenter", "util-linux"), ("dockerd", "docker.io"))
    workdir = Path(__import__("tempfile").mkdtemp(prefix="eplcompose-"))  # short socket paths
    d = Dockerd(workdir, tmp_path / "docker.log")
    try:
        d.start()
    except DockerUnavailable as exc:
        d.stop()
        shutil.rmtree(workdir, ignore_errors=True)
        pytest.skip(f"Docker cannot start here: {exc}")
    yield d
    d("image", "prune", "-f", check=False)  # the cached data-root keeps only tagged images
    d.stop()
    shutil.rmtree(workdir, ignore_errors=True)
    assert not os.path.exists(f"/run/netns/{d.netns_name}"), "dockerd's namespace left behind"


@pytest.mark.timeout(900)
def test_compose_up_cell_operational_capture_decodes_down_clean(dockerd: Dockerd, tmp_path):
    require_tools("tshark")
    d, timings, t = dockerd, {}, time.monotonic()
    t_start = t
    compose = compose_command(d)
    base = d.base_image()
    t = _phase(timings, "base image", t)
    py = d("run", "--rm", "--network", "none", "--entrypoint", "python3", base, "-c",
           "import sys; print('%d.%d' % sys.version_info[:2])").strip()
    assert py == "%d.%d" % IMAGE_PY, f"base image has Python {py}, wheels are for {IMAGE_PY}"
    wheels = dependency_wheels(tmp_path / "docker.log")
    ctx = build_context(tmp_path, wheels)
    t = _phase(timings, "wheels", t)

    captures = tmp_path / "captures"
    captures.mkdir()
    os.chown(captures, CAPTURE_OWNER, CAPTURE_OWNER)
    os.chmod(captures, 0o755)  # only its owner (and DAC_OVERRIDE) may write
    project = f"eplcelltest{os.getpid()}"
    env = dict(d.env, EPLCELL_IMAGE=IMAGE, EPLCELL_BASE=base, EPLCELL_PIP_NO_INDEX="1",
               EPLCELL_CYCLE_US=str(CYCLE_US), EPLCELL_CAPTURE_DIR=str(captures),
               EPLCELL_CAPTURE="cell.pcap")
    cmd = [*compose, "-f", str(ctx / "docker-compose.yml"), "-p", project]
    log = tmp_path / "docker.log"
    run([*cmd, "build", "mn_panel"], timeout=600, env=env, log=log)
    t = _phase(timings, "image build", t)

    links_before = sorted(d.interfaces())
    wall_up = time.time()
    try:
        run([*cmd, "up", "-d", "--no-build"], timeout=180, env=env, log=log)
        deadline = time.monotonic() + HEALTHY_WITHIN_S
        states: dict[str, tuple[str, str]] = {}
        while time.monotonic() < deadline:
            states = inspect_states(d, project)
            exited = {s: v for s, v in states.items() if v[0] != "running"}
            assert not exited, (f"containers stopped: {exited}\n"
                                + run([*cmd, "logs", "--tail", "30"], timeout=60, env=env,
                                      check=False).stdout.decode(errors="replace"))
            if set(states) == set(SERVICES) and all(h == "healthy" for _, h in states.values()):
                break
            time.sleep(1)
        t = _phase(timings, "all healthy", t)
        assert set(states) == set(SERVICES) and all(h == "healthy" for _, h in states.values()), (
            f"not all healthy in {HEALTHY_WITHIN_S} s: {states}\n"
            + "\n".join(last_check(d, project, s) for s, (_, h) in states.items()
                        if h != "healthy") + "\n"
            + run([*cmd, "logs", "--tail", "30"], timeout=60, env=env,
                  check=False).stdout.decode(errors="replace"))
        # the MN's healthy verdict says why: every CN OPERATIONAL (a later check may already
        # see a CN rebooting after a stall of the shared machine: that is the cell's business)
        mn_line = healthy_output(d, project, "mn_panel")
        assert "node 240 OPERATIONAL" in mn_line, mn_line
        for cn in (1, 2, 3):
            assert f"CN{cn}=OPERATIONAL" in mn_line, mn_line
        time.sleep(3)  # some cycles in OPERATIONAL into the capture
    finally:
        down = run([*cmd, "down", "--timeout", "10"], timeout=120, env=env, check=False, log=log)
        t = _phase(timings, "down", t)
    assert down.returncode == 0, down.stderr.decode(errors="replace")

    # nothing left: containers, networks, container namespaces, interfaces
    label = f"label=com.docker.compose.project={project}"
    assert d("ps", "-aq", "--filter", label).split() == []
    assert d("network", "ls", "-q", "--filter", label).split() == []
    # Docker unmounts a container's namespace at once and deletes the empty file a minute
    # later: what counts is that no namespace is still mounted there
    netns_dir = str(d.workdir / "exec" / "netns")
    with open("/proc/self/mountinfo") as f:
        mounted = [line.split()[4] for line in f if line.split()[4].startswith(netns_dir)]
    assert mounted == [], f"container namespaces still mounted: {mounted}"
    assert sorted(d.interfaces()) == links_before, "a bridge or veth of the cell is left"

    pcap = captures / "cell.pcap"
    assert pcap.stat().st_uid == CAPTURE_OWNER, "the pcap should belong to the folder's owner"
    assert tshark(pcap, "-Y", "_ws.malformed || _ws.expert") == []
    rows = tshark(pcap, "-Y", "epl", "-T", "fields", "-e", "frame.time_epoch", "-e", "epl.mtyp",
                  "-e", "epl.src", "-e", "epl.dest")
    assert len(rows) == len(tshark(pcap)), "every frame in the capture is POWERLINK"
    kinds: dict[str, set[tuple[str, str]]] = {}
    for row in rows:
        _, mtyp, src, dst = row.split("\t")
        kinds.setdefault(mtyp, set()).add((src, dst))
    assert {"1", "3", "4", "5", "6"} <= set(kinds), sorted(kinds)  # SoC PReq PRes SoA ASnd
    assert {dst for _, dst in kinds["3"]} == {"1", "2", "3"}, kinds["3"]  # PReq to each CN
    assert {src for src, _ in kinds["4"]} >= {"1", "2", "3"}, kinds["4"]  # PRes from each CN
    with open(pcap, "rb") as f:
        records = list(read_pcap(f))
    # each SoC carries its own NetTime/RelativeTime: two equal ones are one frame seen twice
    socs = [r.data for r in records if r.data[14] & 0x7F == 0x01]
    assert len(set(socs)) == len(socs), "SoC frames captured twice (reflected by the bridge)"
    stamps = [float(r.split("\t")[0]) for r in rows]
    assert wall_up - 5 < stamps[0] < stamps[-1] < time.time(), "kernel CLOCK_REALTIME stamps"
    timings["total"] = round(time.monotonic() - t_start, 1)
    print(f"\ncompose test phases (s): {timings}; {len(rows)} frames captured")
