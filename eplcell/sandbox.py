"""The cell for a user without root: the same network namespaces, veths, bridge and raw
Ethernet frames, inside a user namespace of the user's own (docs/DESIGN.md, "Hosts and links").

Linux lets an unprivileged user make a user namespace in which they hold every capability over
the network and mount namespaces made there: enough to add namespaces, veth pairs and a bridge
and to open AF_PACKET sockets on them, all invisible to (and unable to touch) the host's own
network. `eplcell up` without root therefore runs as two processes:

* the *outer* one stays in the user's own network namespace: it forwards the HMI from the host's
  127.0.0.1 to the panel's UNIX socket in the run folder (eplcell.hmi_forward), passes a stop
  on, and returns the inner one's exit code;
* the *inner* one is `eplcell up` again, started by `unshare --user --map-root-user --net
  --mount`: uid 0 in its own user namespace, a tmpfs on /run for `ip netns` (seen only in its
  mount namespace), and from there the very same Cell as with root.

What stays out of reach is real time: SCHED_FIFO, mlockall beyond RLIMIT_MEMLOCK and
/dev/cpu_dma_latency need privileges of the host, so the nodes run at normal priority
(`--rt` asks for it anyway; what is refused is logged). When the namespaces are over, so is the
segment: the kernel removes it with the last process, even after a kill -9.

Tools that act on a running sandboxed cell (`eplcell fault`) join it through
:func:`reenter_argv`: the inner process's PID is in the run folder (``sandbox.pid``).
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

#: set in the inner process's environment
ENV = "EPLCELL_SANDBOX"
#: the outer process's HMI address, printed by the inner one (which cannot reach the host)
HMI_URL_ENV = "EPLCELL_HMI_URL"
#: the inner process's PID, in the run folder: what tools join
PID_FILE = "sandbox.pid"
_UNSHARE = ["unshare", "--user", "--map-root-user", "--net", "--mount", "--propagation",
            "private"]


def inside() -> bool:
    """True in the inner process (and everything it starts)."""
    return os.environ.get(ENV) == "1"


def unavailable_reason() -> str | None:
    """Why a sandboxed cell cannot be made here (None when it can)."""
    if shutil.which("unshare") is None:
        return "util-linux's unshare is not installed"
    if shutil.which("ip") is None:
        return "iproute2 (ip) is not installed"
    try:
        r = subprocess.run([*_UNSHARE, "true"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"unshare failed: {exc}"
    if r.returncode:
        why = (r.stderr.strip().splitlines() or ["refused"])[-1]
        return (f"unprivileged user namespaces are refused here ({why}; see the sysctl "
                "user.max_user_namespaces)")
    return None


def prepare() -> None:
    """In the inner process: a /run/netns of its own for `ip netns`, loopback up.

    /run belongs to the host's root, so the sandbox mounts a tmpfs over it; the mount exists
    only in the sandbox's mount namespace.
    """
    if not os.access("/run/netns", os.W_OK):
        subprocess.run(["mount", "-t", "tmpfs", "-o", "mode=755", "eplcell-run", "/run"],
                       check=True, capture_output=True)
        os.makedirs("/run/netns", exist_ok=True)
    subprocess.run(["ip", "link", "set", "lo", "up"], check=False, capture_output=True)


def run(argv: list[str], run_dir: str, hmi_port: int | None) -> int:
    """The outer process: start the inner `eplcell up ARGV` in its sandbox, forward the HMI,
    wait. ``argv`` must carry ``--run-dir run_dir`` (both sides use that folder)."""
    fwd = None
    env = dict(os.environ, **{ENV: "1"})
    if hmi_port is not None:
        from eplcell.hmi_forward import HmiForwarder

        try:
            fwd = HmiForwarder(Path(run_dir, "hmi.sock"), port=hmi_port).start()
            env[HMI_URL_ENV] = fwd.url
        except OSError as exc:
            print(f"eplcell: the HMI is not forwarded to the host: {exc}", file=sys.stderr)
    inner = subprocess.Popen([*_UNSHARE, sys.executable, "-m", "eplcell", *argv], env=env)
    Path(run_dir, PID_FILE).write_text(f"{inner.pid}\n")

    def _pass_on(signum: int, frame: object) -> None:
        inner.send_signal(signum)

    old = {s: signal.signal(s, _pass_on) for s in (signal.SIGTERM, signal.SIGHUP)}
    # Ctrl-C reaches the inner process from the terminal itself: here it only waits
    old[signal.SIGINT] = signal.signal(signal.SIGINT, lambda *_: None)
    try:
        return inner.wait()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if fwd is not None:
            fwd.stop()


def reenter_argv(run_dir: str | os.PathLike, argv: list[str]) -> list[str] | None:
    """The command that runs ``python -m eplcell ARGV`` inside the sandbox of the cell in
    `run_dir` (None: that cell is not sandboxed, or it has ended)."""
    try:
        pid = int(Path(run_dir, PID_FILE).read_text())
    except (OSError, ValueError):
        return None
    # unshare's child is the inner eplcell (unshare execs it): its namespaces are the cell's
    if not Path(f"/proc/{pid}").exists():
        return None
    return ["nsenter", "--target", str(pid), "--user", "--mount", "--net", "--",
            sys.executable, "-m", "eplcell", *argv]


def join(run_dir: str | os.PathLike) -> None:
    """Run this command again inside the sandbox of the cell in `run_dir`, if that cell is
    sandboxed and this process is outside it (a tool of a plain user acting on the segment:
    `eplcell fault`); returns when there is nothing to join."""
    if inside() or os.geteuid() == 0:
        return
    args = sys.argv[1:]
    if "--run-dir" not in args and not any(a.startswith("--run-dir=") for a in args):
        args = [*args, "--run-dir", str(run_dir)]
    cmd = reenter_argv(run_dir, args)
    if cmd is not None:
        os.execvpe(cmd[0], cmd, dict(os.environ, **{ENV: "1"}))
