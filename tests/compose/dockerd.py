"""A Docker engine of the test's own, in a network namespace of its own, and an offline base image.

Nothing here touches the host's network or its Docker (if any): dockerd is started with
``nsenter --net=/run/netns/<ns>`` (``ip netns exec`` would hide the cgroup mounts dockerd needs),
``--iptables=false``, and its socket, pidfile and exec-root in a temporary folder. Its data-root
is kept under CACHE_DIR between runs (so the base image and the dependency layer of the image
are built once), guarded by a lock; a second run at the same time gets a temporary data-root.

No registry is reachable, so the base image is made from Debian packages: ``debootstrap
--variant=minbase bookworm`` from the machine's configured mirror, with python3 and its venv
module, imported as ``eplcell-base:test``. Its tarball is cached too.
"""
from __future__ import annotations

import contextlib
import fcntl
import glob
import hashlib
import os
import re
import secrets
import shutil
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from epltools import netns

CACHE_DIR = Path(os.environ.get("EPLCELL_TEST_CACHE", "/var/cache/eplcell-test"))
NETNS_PREFIX = "compose"
BASE_IMAGE = "eplcell-base:test"
BASE_PACKAGES = ("python3", "python3-venv")
SUITE = "bookworm"
DEFAULT_MIRROR = "http://deb.debian.org/debian"


class DockerUnavailable(RuntimeError):
    """Docker cannot run here at all (the test skips with this message)."""


def run(argv: list[str], *, timeout: float, env: dict | None = None, check: bool = True,
        input: bytes | None = None, log: Path | None = None) -> subprocess.CompletedProcess:
    """Run a command; on failure the error carries the tail of its output."""
    proc = subprocess.run(argv, capture_output=True, timeout=timeout, env=env, input=input)
    if log is not None:
        with open(log, "ab") as f:
            f.write(b"$ " + " ".join(argv).encode() + b"\n" + proc.stdout + proc.stderr)
    if check and proc.returncode != 0:
        tail = (proc.stdout + proc.stderr).decode(errors="replace")[-3000:]
        raise RuntimeError(f"{' '.join(argv)} exited {proc.returncode}:\n{tail}")
    return proc


def debian_mirror() -> str:
    """The Debian archive URL this machine's apt uses (sources.list or deb822 .sources)."""
    files = ["/etc/apt/sources.list", *sorted(glob.glob("/etc/apt/sources.list.d/*"))]
    for path in files:
        try:
            text = Path(path).read_text()
        except OSError:
            continue
        for stanza in re.split(r"\n\s*\n", text):
            uris = re.search(r"^URIs:\s*(\S+)", stanza, re.M)
            suites = re.search(r"^Suites:\s*(.+)$", stanza, re.M)
            if uris and suites and SUITE in suites.group(1).split():
                return uris.group(1).rstrip("/")
        for m in re.finditer(rf"^deb\s+(?:\[[^\]]*\]\s+)?(\S+)\s+{SUITE}\s", text, re.M):
            return m.group(1).rstrip("/")
    return DEFAULT_MIRROR


def base_tarball(log: Path) -> Path:
    """The cached minbase root file system tarball, made by debootstrap if missing."""
    key = hashlib.sha256(f"{SUITE} minbase {' '.join(BASE_PACKAGES)}".encode()).hexdigest()[:12]
    tar = CACHE_DIR / f"{SUITE}-minbase-{key}.tar"
    if tar.exists():
        return tar
    if shutil.which("debootstrap") is None:
        raise DockerUnavailable("debootstrap is not installed (scripts/setup-test-env, or "
                                "apt-get install debootstrap)")
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(prefix="rootfs-", dir=CACHE_DIR))
    root.chmod(0o755)  # the image's "/": mkdtemp's 0700 would lock every other user out
    try:
        run(["debootstrap", "--variant=minbase", f"--include={','.join(BASE_PACKAGES)}",
             SUITE, str(root), debian_mirror()], timeout=600, log=log)
        tmp = tar.with_suffix(".tmp")
        run(["tar", "-C", str(root), "-cf", str(tmp), "."], timeout=120)
        os.replace(tmp, tar)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return tar


@dataclass
class Dockerd:
    """dockerd in a fresh network namespace; ``env`` points docker clients at it."""

    workdir: Path
    log: Path
    netns_name: str = ""
    data_root: Path | None = None
    proc: subprocess.Popen | None = None
    _lock: int | None = None
    _started: list[str] = field(default_factory=list)

    @property
    def sock(self) -> Path:
        return self.workdir / "docker.sock"

    @property
    def env(self) -> dict[str, str]:
        return dict(os.environ, DOCKER_HOST=f"unix://{self.sock}", COMPOSE_INTERACTIVE_NO_CLI="1")

    @property
    def docker(self) -> str:
        # the client of the same package as dockerd, when there is one
        return "/usr/bin/docker" if os.path.exists("/usr/bin/docker") else shutil.which("docker")

    def _data_root(self) -> Path:
        shared = CACHE_DIR / "docker-root"
        CACHE_DIR.mkdir(parents=True, exist_ok=True)
        fd = os.open(CACHE_DIR / "docker-root.lock", os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return self.workdir / "data"  # another run holds the cache: start cold
        self._lock = fd
        return shared

    def start(self) -> "Dockerd":
        if os.geteuid() != 0:
            raise DockerUnavailable("needs root (dockerd, network namespaces)")
        missing = [b for b in ("dockerd", "nsenter", "ip") if shutil.which(b) is None]
        if missing or not self.docker:
            raise DockerUnavailable(f"not installed: {', '.join(missing or ['docker'])} "
                                    "(scripts/setup-test-env, or apt-get install docker.io "
                                    "docker-compose)")
        netns.cleanup_stale(NETNS_PREFIX)  # leftovers of a killed run (and its dockerd)
        self.netns_name = f"{NETNS_PREFIX}-{os.getpid()}-{secrets.token_hex(2)}"
        run(["ip", "netns", "add", self.netns_name], timeout=10)
        run(["ip", "-n", self.netns_name, "link", "set", "lo", "up"], timeout=10)
        self.data_root = self._data_root()
        argv = ["nsenter", f"--net=/run/netns/{self.netns_name}", "dockerd",
                "--data-root", str(self.data_root), "--exec-root", str(self.workdir / "exec"),
                "--pidfile", str(self.workdir / "docker.pid"), "-H", f"unix://{self.sock}",
                # no userland proxy: bridge ports in hairpin mode, the harder case for the
                # capture (its own multicast frames come back to the MN's namespace)
                "--iptables=false", "--ip-masq=false", "--userland-proxy=false",
                "--log-level", "warn"]
        with open(self.log, "ab") as logf:
            self.proc = subprocess.Popen(argv, stdout=logf, stderr=subprocess.STDOUT,
                                         start_new_session=True)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise DockerUnavailable(f"dockerd exited {self.proc.returncode}: "
                                        f"{self.log.read_text(errors='replace')[-1500:]}")
            if self.sock.exists() and run([self.docker, "info"], timeout=20, env=self.env,
                                          check=False).returncode == 0:
                return self
            time.sleep(0.3)
        raise DockerUnavailable(f"dockerd did not answer in 60 s: "
                                f"{self.log.read_text(errors='replace')[-1500:]}")

    def __call__(self, *args: str, timeout: float = 120, check: bool = True,
                 input: bytes | None = None) -> str:
        return run([self.docker, *args], timeout=timeout, env=self.env, check=check,
                   input=input, log=self.log).stdout.decode()

    def base_image(self) -> str:
        """Import the Debian base image (from the cached debootstrap tarball) if missing."""
        if run([self.docker, "image", "inspect", BASE_IMAGE], timeout=30, env=self.env,
               check=False).returncode == 0:
            return BASE_IMAGE
        tar = base_tarball(self.log)
        with open(tar, "rb") as f:
            subprocess.run([self.docker, "import", "-", BASE_IMAGE], stdin=f, env=self.env,
                           check=True, timeout=300, capture_output=True)
        return BASE_IMAGE

    def interfaces(self) -> list[str]:
        """Links in dockerd's namespace (lo and docker0 are its own; anything else is a leftover)."""
        out = run(["ip", "-n", self.netns_name, "-o", "link", "show"], timeout=10).stdout.decode()
        return [line.split(":")[1].strip().split("@")[0] for line in out.splitlines()]

    def stop(self) -> None:
        """Stop dockerd (and its containerd), remove the namespace and the temporary folder."""
        if self.proc is not None and self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
        if self.netns_name:
            netns._remove_netns([self.netns_name])  # kills anything still in it, then deletes
        exec_root = self.workdir / "exec"
        if exec_root.exists():  # netns bind mounts of a dockerd that died
            for mnt in sorted(exec_root.rglob("*"), reverse=True):
                if os.path.ismount(mnt):
                    subprocess.run(["umount", "-l", str(mnt)], check=False)
        if self._lock is not None:
            os.close(self._lock)
            self._lock = None
