"""Helpers every test package shares: waiting for a condition, free ports, files that other
processes write, stopping a process, skipping with the install line when a tool is missing.
Import them from here (``from tests.helpers import ...``)."""
from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import pytest

T = TypeVar("T")
#: the repository root (the tests' processes run with it on PYTHONPATH)
ROOT = Path(__file__).resolve().parents[1]
#: the one command that installs every tool the tests use (the README's second command runs it)
SETUP_COMMAND = "scripts/setup-test-env"
#: errors a condition may raise while another process is still writing what it reads
TRANSIENT = (OSError, ValueError, KeyError, TypeError)


def wait_for(pred: Callable[[], T], timeout: float, what: str, step: float = 0.05,
             transient: tuple[type[BaseException], ...] = TRANSIENT) -> T:
    """The first true value of ``pred()`` within ``timeout`` s (``transient`` errors count as
    not yet); AssertionError naming ``what`` when there is none."""
    end = time.monotonic() + timeout
    while True:
        try:
            v = pred()
        except transient:
            v = None
        if v:
            return v
        if time.monotonic() >= end:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(step)


def eventually(pred: Callable[[], object], timeout: float = 3.0, step: float = 0.01) -> bool:
    """Whether ``pred()`` becomes true within ``timeout`` s (for ``assert eventually(...)``)."""
    try:
        wait_for(pred, timeout, "", step, ())
    except AssertionError:
        return False
    return True


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def http_get(url: str, timeout: float = 5.0) -> tuple[int, bytes]:
    """(status, body) of a GET, an HTTP error status included."""
    import urllib.error
    import urllib.request

    try:
        with urllib.request.urlopen(url, timeout=timeout) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def read_json(path: str | os.PathLike) -> dict:
    """A JSON file another process writes; {} while it is absent or half written."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}


def child_env(**extra: str) -> dict[str, str]:
    """The environment of a child process that runs this checkout's code."""
    return {**os.environ, "PYTHONPATH": str(ROOT), **extra}


def stop_process(p: subprocess.Popen, timeout: float = 10.0) -> None:
    """SIGTERM, then SIGKILL after ``timeout`` s; reaped either way."""
    if p.poll() is None:
        p.terminate()
    try:
        p.wait(timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait(5)


def install_hint(package: str) -> str:
    """Where a missing tool comes from: the set-up command, or its Debian package."""
    return f"run {SETUP_COMMAND} as root (or: apt-get install {package})"


def missing_tool(tool: str, package: str | None = None) -> str | None:
    """None when ``tool`` is on PATH; else a skip reason that says how to install it."""
    if shutil.which(tool):
        return None
    return f"{tool} is not installed: {install_hint(package or tool)}"


def needs_tool(tool: str, package: str | None = None) -> pytest.MarkDecorator:
    """A skip mark for a test (or ``pytestmark``) that runs ``tool``."""
    reason = missing_tool(tool, package)
    return pytest.mark.skipif(reason is not None, reason=reason or "")


def require_tools(*tools: str | tuple[str, str]) -> None:
    """Skip the running test unless every tool (a name, or (name, Debian package)) is there."""
    for t in tools:
        tool, package = (t, t) if isinstance(t, str) else t
        reason = missing_tool(tool, package)
        if reason:
            pytest.skip(reason)


def pip_hint(extra: str = "test") -> str:
    """Where a missing Python package comes from."""
    return f"run {SETUP_COMMAND} as root (or: pip install -e '.[{extra}]')"


def ink_by_panel(png: str | os.PathLike, panels: int) -> list[int]:
    """Coloured pixels in each of ``panels`` side-by-side columns of a picture. Data is drawn
    in colour (matplotlib's cycle, the HMI's ball and robot); axes, text and a panel's "no
    data" note are black or grey, so an empty panel counts (next to) nothing."""
    import matplotlib.image as mpimg
    import numpy as np

    rgb = mpimg.imread(str(png))[..., :3]
    coloured = (rgb.max(axis=2) - rgb.min(axis=2)) > 0.25
    return [int(c.sum()) for c in np.array_split(coloured, panels, axis=1)]


#: the plain user the unprivileged tests run as
PLAIN_UID = 65534


def as_plain_user(argv: list[str], env: dict[str, str]) -> list[str] | str:
    """``argv`` run as uid 65534 (nobody), no capabilities, or why that cannot be done here.

    The interpreter and this checkout must be readable by that user. A directory on the way to
    them that others cannot enter (/root, 0700, which holds pyenv's Python on the CI machine;
    the 0700 folder of `mktemp -d` that a clean clone of CI's may sit in) is then covered, in a
    private mount namespace made as root and gone with the process, by a fresh readable
    directory that holds only what is needed from it, bind-mounted from the real one: the
    entry on the way (or every entry, when the closed directory is the checkout itself).
    Nothing on the host changes.
    """
    for tool in ("unshare", "setpriv", "mount"):
        if shutil.which(tool) is None:
            return f"{tool} is missing (util-linux); install it with {SETUP_COMMAND}"
    if os.geteuid() != 0:
        return "needs root to become the plain user"
    import sysconfig

    needed = {Path(sys.prefix).resolve(), Path(sysconfig.get_paths()["purelib"]).resolve(),
              ROOT.resolve()}
    cover: dict[Path, set[Path]] = {}  # closed directory -> the entries to show in it
    for p in sorted(needed):
        closed = _closed_on_the_way(p)
        if closed is None:
            continue
        below = p.relative_to(closed).parts
        if below and not _traversable_by_others(p, stop=closed / below[0]):
            return f"{p} is not readable by a plain user"
        cover.setdefault(closed, set()).update(
            [closed / below[0]] if below else closed.iterdir())
    env_args = [f"{k}={v}" for k, v in env.items()]
    inner = ["setpriv", "--reuid", str(PLAIN_UID), "--regid", str(PLAIN_UID), "--clear-groups",
             "--inh-caps=-all", "env", *env_args, *argv]
    if not cover:
        return inner
    # the real directories stay reachable under a tmpfs of the namespace's own (on the host
    # only the empty mount point remains, one for all runs)
    keep = "/run/eplcell-cover"
    script = [f'mkdir -p {keep}', f'mount -t tmpfs -o mode=700 eplcell-keep {keep}']
    for i, (closed, entries) in enumerate(sorted(cover.items())):
        script += [f'mkdir {keep}/{i}', f'mount --bind "{closed}" {keep}/{i}',
                   f'mount -t tmpfs -o mode=755 eplcell-cover "{closed}"']
        for e in sorted(entries):
            make = "mkdir -p" if e.is_dir() else "touch"
            script += [f'{make} "{e}"', f'mount --bind "{keep}/{i}/{e.name}" "{e}"']
    script.append('exec "$@"')
    return ["unshare", "--mount", "--propagation", "private", "sh", "-c", "; ".join(script),
            "sh", *inner]


def _closed_on_the_way(path: Path) -> Path | None:
    """The outermost directory on the way to ``path`` (itself included) that others cannot
    enter, or None."""
    for p in [*reversed(path.parents), path]:
        if p.exists() and not os.stat(p).st_mode & 0o001:
            return p
    return None


def _traversable_by_others(path: Path, stop: Path | None = None) -> bool:
    """Others can enter every directory from ``path`` up to ``stop`` (else up to /)."""
    for p in [path, *path.parents]:
        if p.exists() and not os.stat(p).st_mode & 0o001:
            return False
        if p == stop:
            break
    return True
