"""The record of faults: ``faults.log`` (every start and end) and ``faults.active.json``.

Every start and end is appended to ``faults.log`` (JSON lines, CLOCK_REALTIME ``t_ns`` as in
captures and status files) so a capture, the latency analysis or a report can line it up; what
is active is kept in ``faults.active.json`` (under a lock) so ``clear``, from any process, can
undo it.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
import secrets
import time
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

from epl.clock import now_ns

from eplcell.faults.errors import FaultError
from eplcell.faults.kinds import END, START, FaultSpec, unavailable
from eplcell.faults.target import RunCell

FAULTS_LOG = "faults.log"
ACTIVE_FILE = "faults.active.json"


def log_event(run_dir: Path, event: dict[str, Any], t_ns: int | None = None) -> dict[str, Any]:
    """Append one JSON line to faults.log with the CLOCK_REALTIME time it happened (now, or
    ``t_ns``)."""
    t = now_ns() if t_ns is None else t_ns
    rec = {"t_ns": t, "time": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t / 1e9))
           + f".{t % 1_000_000_000 // 1000:06d}Z", **event}
    with open(run_dir / FAULTS_LOG, "a") as f:
        f.write(json.dumps(rec) + "\n")
    return rec


def read_log(run_dir: str | os.PathLike) -> list[dict[str, Any]]:
    try:
        lines = Path(run_dir, FAULTS_LOG).read_text().splitlines()
    except OSError:
        return []
    out = []
    for line in lines:
        with contextlib.suppress(ValueError):
            out.append(json.loads(line))
    return out


@contextlib.contextmanager
def _registry(run_dir: Path) -> Iterator[list[dict[str, Any]]]:
    """The active faults, read and written back under an exclusive lock."""
    with open(run_dir / "faults.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        path = run_dir / ACTIVE_FILE
        try:
            active = json.loads(path.read_text())
        except (OSError, ValueError):
            active = []
        yield active
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(active, indent=1))
        os.replace(tmp, path)


def active_faults(run: RunCell) -> list[dict[str, Any]]:
    try:
        return json.loads((run.run_dir / ACTIVE_FILE).read_text())
    except (OSError, ValueError):
        return []


# -- injecting and undoing -----------------------------------------------------------------------
def inject(run: RunCell, spec: FaultSpec) -> dict[str, Any]:
    """Start one fault; returns its record (``id`` ends it with :func:`end`)."""
    why = unavailable(run, spec.kind)
    if why:
        raise FaultError(why)
    ref = run.node(spec.node)
    fid = f"{spec.kind}-{ref.node_id}-{secrets.token_hex(3)}"
    with _registry(run.run_dir) as active:
        for a in active:
            if a["node"] == ref.name and _conflicts(a["kind"], spec.kind):
                raise FaultError(f"{ref.name} already has a {a['kind']} fault ({a['id']}); "
                                 f"eplcell fault clear {ref.name} first")
        # the fault's time is the moment before it acts: a kill waits for the process to die
        # and a link change for `ip`, and the MN may drop the node meanwhile (stamped after
        # the act, 1 kill in 7 began after the MN's reset and showed no detection at all)
        t0 = now_ns()
        state = START[spec.kind](run, ref, spec, fid)
        rec = {"id": fid, "kind": spec.kind, "node": ref.name, "node_id": ref.node_id,
               "params": _params(spec), "state": state}
        logged = log_event(run.run_dir, {"event": "start", **_public(rec)}, t_ns=t0)
        rec["t_ns"] = logged["t_ns"]
        active.append(rec)
    return rec


def end(run: RunCell, fault_id: str, reason: str = "ended", *, final: bool = False
        ) -> dict[str, Any]:
    """Undo one active fault; returns the logged end record. `final`: the cell is stopping,
    so a killed appliance is not started again."""
    with _registry(run.run_dir) as active:
        for i, rec in enumerate(active):
            if rec["id"] == fault_id:
                break
        else:
            raise FaultError(f"no active fault {fault_id!r}")
        result = END[rec["kind"]](run, rec, final)
        del active[i]
        return log_event(run.run_dir, {"event": "end", **_public(rec), "reason": reason,
                                       "duration_s": (now_ns() - rec["t_ns"]) / 1e9, **result})


def clear(run: RunCell, node: str | int | None = None, reason: str = "clear", *,
          final: bool = False) -> list[dict]:
    """End every active fault (of one node if given), newest first."""
    name = run.node(node).name if node is not None else None
    ids = [a["id"] for a in reversed(active_faults(run)) if name is None or a["node"] == name]
    return [end(run, fid, reason, final=final) for fid in ids]


def clear_run(run_dir: str | os.PathLike, reason: str = "clear") -> list[dict]:
    """:func:`clear` for a run folder that may have no faults at all (the cell's stop)."""
    if not Path(run_dir, ACTIVE_FILE).exists():
        return []
    return clear(RunCell.load(run_dir), None, reason, final=True)


@contextlib.contextmanager
def fault(run: RunCell, spec: FaultSpec) -> Iterator[dict[str, Any]]:
    """``with fault(run, spec) as rec:`` the fault lasts for the with-block."""
    rec = inject(run, spec)
    try:
        yield rec
    finally:
        with contextlib.suppress(FaultError):
            end(run, rec["id"])


def _conflicts(a: str, b: str) -> bool:
    return a == b or {a, b} == {"stop", "kill"}


def _params(spec: FaultSpec) -> dict[str, Any]:
    if spec.kind == "impair":
        return asdict(spec.impairment)  # type: ignore[arg-type]
    if spec.kind == "link":
        return {"how": spec.link_how}
    return {}


def _public(rec: dict[str, Any]) -> dict[str, Any]:
    return {k: rec[k] for k in ("id", "kind", "node", "node_id", "params")}

