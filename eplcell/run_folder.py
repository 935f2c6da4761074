"""The run folder's protocol: what one process of the cell leaves there for the others.

`eplcell up` (:mod:`eplcell.cell`) writes it, `eplcell fault`, `eplcell sdo`, the soak and the
tests read it; none of them needs the others' code, only this. The files, per appliance NAME
(docs/DESIGN.md, "Run folder"):

- ``NAME.pid``: the pid (and process group) of the appliance's current process;
- ``NAME.argv.json``: how to start it again: ``argv``, ``netns`` (or null), ``log`` and
  ``nice`` (for its session's autogroup, which ``nice -n`` in argv does not reach);
- ``NAME.down``: present while it is down on purpose (`eplcell fault kill`), not a failure;
- ``NAME.log``, ``NAME.status.json`` (the node runtime's status), ``NAME.app.json`` (its
  application's figures), ``NAME.latency.npz`` (the panel's and the camera's latency samples
  with their times, saved at the end of a run: the self-score's window);
- ``topology.json``: where every appliance runs (:class:`eplcell.cell.Topology`);
- ``cell.pid``: the process whose run it is (RunFolder.begin);
- ``mn_panel.sock`` (the MN's control socket), ``hmi.token``, ``hmi.sock`` (the HMI's UNIX
  socket), ``faults.log``, ``report.json``.
"""
from __future__ import annotations

import json
import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from epltools.netns import pid_alive as alive

#: where `eplcell up` puts run folders; ``current`` there links to the latest one
RUNS_ROOT = Path(os.environ.get("TMPDIR", "/tmp"), "eplcell")


#: what a run leaves besides its logs (which later runs append to) and the HMI's operator token
#: (kept, so a bookmarked HMI address still works); a new run in the folder removes them first
#: (RunFolder.begin)
RUN_OUTPUTS = ("*.pid", "*.argv.json", "*.down", "*.status.json", "*.app.json",
               "*.latency.npz", "topology.json", "summary.json", "score.npz", "score.json",
               "score.live.json", "report.json", "report.png", "faults.log",
               "faults.active.json", "hmi.sock", "mn_panel.sock")

#: the process whose run the folder holds (`eplcell up`, or the outer one of a sandboxed cell)
CELL_PID = "cell.pid"

#: the checkout (or site-packages) this eplcell runs from
CODE_ROOT = Path(__file__).resolve().parents[1]


def child_env() -> dict[str, str]:
    """The environment of the cell's processes: this eplcell's code first on the path (so a
    respawned or stand-in process runs the same code as the one that started the cell),
    unbuffered output (their logs are read live)."""
    path = os.environ.get("PYTHONPATH", "")
    return dict(os.environ, PYTHONUNBUFFERED="1",
                PYTHONPATH=os.pathsep.join(p for p in (str(CODE_ROOT), path) if p))


def set_autogroup_nice(pid: int, nice: int) -> bool:
    """Give the session ``pid`` leads the nice value its process has.

    Each appliance runs in a session of its own, and with autogroups on (sched(7),
    /proc/sys/kernel/sched_autogroup_enabled, the default on desktop kernels) each session is
    a scheduling group: CPU is shared between the groups by the group's nice, and a process's
    own nice only counts inside its group. Without this, ``nice -n 10`` left the vision PC
    and the scorer level with the POWERLINK nodes (eplcell.cell.NICENESS). Without
    CAP_SYS_ADMIN the kernel takes one such change per 100 ms (EAGAIN otherwise), hence the
    retries.
    """
    for _ in range(4):
        try:
            Path(f"/proc/{pid}/autogroup").write_text(f"{nice}\n")
            return True
        except BlockingIOError:
            time.sleep(0.11)
        except OSError:  # no autogroups in this kernel, or not ours to change
            return False
    return False


class RunFolderError(RuntimeError):
    """A folder that is not (or no longer) a cell's run folder; the message is one line."""


def read_json(path: str | os.PathLike) -> dict | None:
    """A JSON file another process writes (atomically or not): None while absent or partial."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


@dataclass(frozen=True)
class RunFolder:
    """One run folder, by path; every method is safe to call from any process."""

    path: Path

    def __init__(self, path: str | os.PathLike) -> None:
        object.__setattr__(self, "path", Path(path))

    # -- file names ---------------------------------------------------------------------------
    def file(self, name: str, suffix: str) -> Path:
        return self.path / f"{name}{suffix}"

    def log(self, name: str) -> Path:
        return self.file(name, ".log")

    def status_file(self, name: str) -> Path:
        return self.file(name, ".status.json")

    def app_file(self, name: str) -> Path:
        return self.file(name, ".app.json")

    def down_marker(self, name: str) -> Path:
        return self.file(name, ".down")

    @property
    def control_socket(self) -> Path:
        """The MN's control socket (`eplcell sdo`, the operator's acknowledgement)."""
        return self.path / "mn_panel.sock"

    @property
    def hmi_token(self) -> Path:
        return self.path / "hmi.token"

    @property
    def hmi_socket(self) -> Path:
        """The HMI's UNIX socket: reachable from the host whatever namespace the panel is in."""
        return self.path / "hmi.sock"

    # -- what the processes write -----------------------------------------------------------
    def status(self, name: str) -> dict | None:
        return read_json(self.status_file(name))

    def app_status(self, name: str) -> dict | None:
        return read_json(self.app_file(name))

    def topology(self) -> dict[str, Any]:
        """``topology.json``; :class:`RunFolderError` when this is no cell's run folder."""
        try:
            return json.loads((self.path / "topology.json").read_text())
        except OSError:
            raise RunFolderError(f"{self.path}: no topology.json: not the run folder of a "
                                 "cell") from None
        except ValueError as exc:
            raise RunFolderError(f"{self.path}/topology.json: {exc}") from None

    def write_topology(self, topology: dict[str, Any]) -> None:
        (self.path / "topology.json").write_text(json.dumps(topology, indent=2))

    # -- processes ----------------------------------------------------------------------------
    def read_pid(self, name: str) -> int | None:
        return _read_int(self.file(name, ".pid"))

    def started(self, name: str, argv: list[str], netns: str | None, pid: int,
                nice: int = 0) -> None:
        """Record a start: how to start it again, its pid; it is no longer down."""
        self.file(name, ".argv.json").write_text(json.dumps(
            {"argv": argv, "netns": netns, "log": str(self.log(name)), "nice": nice}, indent=1))
        self.file(name, ".pid").write_text(f"{pid}\n")
        self.down_marker(name).unlink(missing_ok=True)

    def respawn(self, name: str) -> subprocess.Popen:
        """Start an appliance again from its ``NAME.argv.json`` (by any process): same argv
        and namespace, log appended, new ``NAME.pid``."""
        spec = json.loads(self.file(name, ".argv.json").read_text())
        argv = spec["argv"]
        if spec.get("netns"):
            argv = ["ip", "netns", "exec", spec["netns"], *argv]
        with open(spec["log"], "ab") as logf:
            p = subprocess.Popen(argv, stdout=logf, stderr=subprocess.STDOUT, env=child_env(),
                                 start_new_session=True)
        if spec.get("nice"):
            set_autogroup_nice(p.pid, spec["nice"])
        self.file(name, ".pid").write_text(f"{p.pid}\n")
        self.down_marker(name).unlink(missing_ok=True)
        return p

    def restarted_elsewhere(self, name: str, own_pid: int) -> int | None:
        """The pid of a live process of ``name`` that another process started (by
        :meth:`respawn`) in place of ``own_pid``; None when there is none."""
        pid = self.read_pid(name)
        return pid if pid is not None and pid != own_pid and alive(pid) else None

    def is_down(self, name: str) -> bool:
        return self.down_marker(name).exists()

    def begin(self) -> list[str]:
        """Ready the folder for a new run of this process (``cell.pid``); the names of what an
        earlier run left there and is gone.

        An earlier run's status files would be read as this run's: the operator saw the old
        run's closed safety relay in ``cn_io.app.json``, never acknowledged the new one, and
        the ball never moved (`eplcell compare` into a used folder). Only a cell's run folder
        (one with ``topology.json``) is cleared; :class:`RunFolderError` while the process of
        another run there still runs (appliances a killed run left behind do not count: its
        namespaces, and what runs in them, go as the new run starts)."""
        owner = self.path / CELL_PID
        pid = _read_int(owner)
        if pid is not None and pid != os.getpid() and _started_before(pid, owner):
            raise RunFolderError(f"{self.path} is in use by the cell of pid {pid} (stop that "
                                 "cell, or give --run-dir another folder)")
        gone = []
        if (self.path / "topology.json").exists():
            for pattern in RUN_OUTPUTS:
                for f in self.path.glob(pattern):
                    f.unlink(missing_ok=True)
                    gone.append(f.name)
        owner.write_text(f"{os.getpid()}\n")
        return sorted(gone)

    # -- the latest run ----------------------------------------------------------------------
    def link_current(self) -> None:
        """Point ``RUNS_ROOT/current`` at this folder when it lives there (what `up` does)."""
        try:
            if self.path.resolve().parent != RUNS_ROOT.resolve():
                return
            tmp = RUNS_ROOT / f".current-{os.getpid()}"
            tmp.unlink(missing_ok=True)
            tmp.symlink_to(self.path.resolve())
            os.replace(tmp, RUNS_ROOT / "current")
        except OSError:
            pass


def _read_int(path: Path) -> int | None:
    try:
        return int(path.read_text())
    except (OSError, ValueError):
        return None


def _started_before(pid: int, pid_file: Path) -> bool:
    """``pid`` is alive and was started before ``pid_file`` was written: the process the file
    names, not a later one that got its number."""
    if not alive(pid):
        return False
    try:
        start_ticks = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])
        boot = next(int(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                    if line.startswith("btime "))
        started = boot + start_ticks / os.sysconf("SC_CLK_TCK")
        return started <= pid_file.stat().st_mtime + 1.0  # btime has whole seconds
    except (OSError, ValueError, IndexError, StopIteration):
        return True


def latest() -> RunFolder:
    """The folder of the latest `eplcell up` (``RUNS_ROOT/current``)."""
    return RunFolder(RUNS_ROOT / "current")
