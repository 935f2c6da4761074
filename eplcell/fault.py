"""Faults injected into a running cell, and their record: what `eplcell fault` does.

A fault acts on one node's link or process, found from the run folder (``topology.json``,
``<name>.pid``, ``<name>.argv.json``). Every start and end is appended to ``faults.log`` (JSON
lines, CLOCK_REALTIME ``t_ns`` as in captures and status files) so a capture, the latency
analysis or a report can line it up; what is active is kept in ``faults.active.json`` so
``clear`` (from any process) can undo it.

Kinds:
- ``impair``: loss, delay and jitter, corruption, duplication, reordering on the node's link,
  with netem's meaning (independent per frame; uniform jitter; reordered frames skip the delay;
  corruption flips one bit, here inside the POWERLINK part so the frame still arrives).
  This kernel has no ``sch_netem`` (CONFIG_NET_SCH_NETEM unset, no modules), so the link is
  *diverted* instead: tc ``clsact`` + ``u32`` + ``mirred`` (all built in) redirect the node's
  outgoing frames (egress of ``epl0``) and the frames the bridge sends it (egress of its bridge
  port ``n<N>``) through a veth pair into a fault namespace, where a relay process applies the
  impairment and puts the frames back on the same devices with ``skb->protocol`` = 0x88B5,
  which the per-protocol filters do not match. No device moves namespace (a move costs ~20 ms,
  enough to drop a CN), and the segment capture, which sees each frame as it enters the bridge,
  still sees exactly what crossed the impaired link.
- ``link``: a pulled cable. ``carrier`` (default): the bridge end of the node's veth goes down,
  so ``epl0`` stays up with no carrier, as with a real cable pulled. ``admin``: ``ip link set
  epl0 down`` in the node's namespace; the kernel then reports ENETDOWN on the node's bound
  packet socket, which today's raw transport raises (the node process ends: a finding).
- ``stop``: SIGSTOP of the appliance's process group (SIGCONT ends it): a hung device.
- ``kill``: SIGKILL of its process group; the end starts it again from ``<name>.argv.json``.

Impair and link need a ``--transport raw`` cell (namespaces); over UDP on loopback there is no
per-node link to act on, and only stop and kill are available.
"""
from __future__ import annotations

import contextlib
import fcntl
import heapq
import json
import os
import random
import secrets
import select
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from epl.clock import mono_ns, now_ns

from eplcell.run_folder import RunFolder, RunFolderError, alive

FAULTS_LOG = "faults.log"
ACTIVE_FILE = "faults.active.json"
KINDS = ("impair", "link", "stop", "kill")
LINK_KINDS = frozenset({"impair", "link"})
#: EtherTypes diverted through the relay: POWERLINK, and IPv4/ARP for traffic on the segment
DIVERTED_PROTOCOLS = (0x88AB, 0x0800, 0x0806)
#: skb->protocol of the frames the relay puts back (IEEE local experimental 1): not diverted
BYPASS_PROTOCOL = 0x88B5
ETH_P_ALL = 0x0003
PACKET_OUTGOING = 4
ETH_HEADER_LEN = 14
#: SCHED_FIFO priority of the link relay (above the nodes' --rt 80? no: below, so a node's own
#: cycle is never delayed by a fault's relay; above every normal process)
RELAY_RT_PRIORITY = 50


class FaultError(RuntimeError):
    """A fault that cannot be injected or undone here; the message is one line for the CLI."""


# -- the cell, as its run folder describes it ------------------------------------------------------
@dataclass(frozen=True)
class NodeRef:
    name: str
    node_id: int | None  # None: an IP host of the cell (plant, vision PC), no POWERLINK node
    netns: str | None  # None over UDP
    port: str | None  # its bridge port in the bridge namespace (raw only)


@dataclass(frozen=True)
class RunCell:
    run_dir: Path
    transport: str
    cycle_us: int
    nodes: dict[str, NodeRef]
    bridge_netns: str | None

    @classmethod
    def load(cls, run_dir: str | os.PathLike) -> RunCell:
        run = Path(run_dir)
        try:
            topo = RunFolder(run).topology()
        except RunFolderError as exc:
            raise FaultError(str(exc)) from None
        nodes = {}
        for name, n in topo.get("nodes", {}).items():
            nid = None if n.get("node_id") is None else int(n["node_id"])
            ns = n.get("netns")
            # bridge ports are named after the namespace's suffix: n<N> for a node, h<i> for
            # a host (epltools.netns.Segment)
            nodes[name] = NodeRef(name, nid, ns, ns.rsplit("-", 1)[1] if ns else None)
        bridge = topo.get("bridge_netns")
        if bridge is None and topo.get("transport") == "raw" and nodes:
            any_ns = next(iter(nodes.values())).netns or ""  # noqa: the same run id for all
            bridge = any_ns.rsplit("-", 1)[0] + "-br"  # Segment naming: <run_id>-n<N>, -br
        return cls(run.resolve(), topo.get("transport", "udp"), int(topo.get("cycle_us", 1000)),
                   nodes, bridge)

    def node(self, key: str | int) -> NodeRef:
        """A node by appliance name (``cn_drive``) or node ID (``2``)."""
        text = str(key).strip()
        if text in self.nodes:
            return self.nodes[text]
        if text.isdigit():
            for ref in self.nodes.values():
                if ref.node_id == int(text):
                    return ref
        known = ", ".join(f"{n} ({r.node_id})" for n, r in self.nodes.items())
        raise FaultError(f"no node {text!r} in this cell; nodes: {known}")

    def pid(self, name: str) -> int:
        pid = RunFolder(self.run_dir).read_pid(name)
        if pid is None:
            raise FaultError(f"{name}: no {name}.pid in {self.run_dir} (cell started by an "
                             "older eplcell?)")
        return pid

    @property
    def fault_netns_prefix(self) -> str:
        return (self.bridge_netns or "eplcell-0-0-br").rsplit("-", 1)[0]


# -- what a fault does ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Impairment:
    """netem-like link impairment; percentages 0..100, times in ms."""

    loss: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    corrupt: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    #: "from": frames the node sends; "to": frames it receives; "both"
    direction: str = "both"
    seed: int | None = None

    def __post_init__(self) -> None:
        for name in ("loss", "corrupt", "duplicate", "reorder"):
            v = getattr(self, name)
            if not 0.0 <= v <= 100.0:
                raise FaultError(f"{name} must be 0..100 %, got {v}")
        if self.delay_ms < 0 or self.jitter_ms < 0 or self.delay_ms > 10_000:
            raise FaultError("delay and jitter must be 0..10000 ms")
        if self.reorder and not self.delay_ms:
            raise FaultError("reorder needs a delay (as in netem: reordered frames skip it)")
        if self.direction not in ("from", "to", "both"):
            raise FaultError(f"direction must be from, to or both, got {self.direction!r}")
        if not any((self.loss, self.delay_ms, self.jitter_ms, self.corrupt, self.duplicate)):
            raise FaultError("an impairment needs at least one of loss, delay, jitter, "
                             "corrupt, duplicate")

    def describe(self) -> str:
        parts = [f"{k} {v:g}%" for k, v in (("loss", self.loss), ("corrupt", self.corrupt),
                                            ("duplicate", self.duplicate),
                                            ("reorder", self.reorder)) if v]
        if self.delay_ms or self.jitter_ms:
            parts.insert(0, f"delay {self.delay_ms:g} ms ± {self.jitter_ms:g} ms")
        return ", ".join(parts) + f" ({self.direction})"


@dataclass(frozen=True)
class FaultSpec:
    kind: str
    node: str  # appliance name or node ID
    impairment: Impairment | None = None
    link_how: str = "carrier"  # link: carrier | admin

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise FaultError(f"unknown fault {self.kind!r}; kinds: {', '.join(KINDS)}")
        if self.kind == "impair" and self.impairment is None:
            raise FaultError("an impair fault needs an Impairment")
        if self.link_how not in ("admin", "carrier"):
            raise FaultError(f"link fault: admin or carrier, got {self.link_how!r}")


def unavailable(run: RunCell, kind: str) -> str | None:
    """Why `kind` cannot be injected into this cell (None when it can)."""
    if kind in LINK_KINDS and run.transport != "raw":
        return (f"'{kind}' acts on a node's link and needs a --transport raw cell (network "
                f"namespaces); this cell runs POWERLINK/UDP on loopback, where only stop and "
                f"kill are available")
    if kind in LINK_KINDS and os.geteuid() != 0:
        return f"'{kind}' changes network namespaces and needs root"
    return None


# -- the record: faults.log and faults.active.json -------------------------------------------------
def log_event(run_dir: Path, event: dict[str, Any]) -> dict[str, Any]:
    """Append one JSON line to faults.log with the CLOCK_REALTIME time it happened."""
    t = now_ns()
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
        state = _START[spec.kind](run, ref, spec, fid)
        rec = {"id": fid, "kind": spec.kind, "node": ref.name, "node_id": ref.node_id,
               "params": _params(spec), "state": state}
        logged = log_event(run.run_dir, {"event": "start", **_public(rec)})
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
        result = _END[rec["kind"]](run, rec, final)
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


# -- backends -------------------------------------------------------------------------------------
def _run(argv: list[str], *, check: bool = True, stdin: str | None = None) -> str:
    p = subprocess.run(argv, input=stdin, capture_output=True, text=True, timeout=20)
    if check and p.returncode != 0:
        raise FaultError(f"{' '.join(argv[:6])} ...: {p.stderr.strip() or p.returncode}")
    return p.stdout


def _link_start(run: RunCell, ref: NodeRef, spec: FaultSpec, fid: str) -> dict:
    if spec.link_how == "admin":
        _run(["ip", "-n", ref.netns, "link", "set", "epl0", "down"])  # type: ignore[list-item]
    else:
        _run(["ip", "-n", run.bridge_netns, "link", "set", ref.port, "down"])  # type: ignore
    return {"how": spec.link_how}


def _link_end(run: RunCell, rec: dict, final: bool) -> dict:
    ref = run.node(rec["node"])
    if rec["state"]["how"] == "admin":
        _run(["ip", "-n", ref.netns, "link", "set", "epl0", "up"])  # type: ignore[list-item]
    else:
        _run(["ip", "-n", run.bridge_netns, "link", "set", ref.port, "up"])  # type: ignore
    return {}


def _signal_group(pid: int, sig: int) -> bool:
    try:
        os.killpg(pid, sig)
        return True
    except ProcessLookupError:
        return False


def _stop_start(run: RunCell, ref: NodeRef, spec: FaultSpec, fid: str) -> dict:
    pid = run.pid(ref.name)
    if not _signal_group(pid, signal.SIGSTOP):
        raise FaultError(f"{ref.name}: process {pid} is not running")
    return {"pid": pid}


def _stop_end(run: RunCell, rec: dict, final: bool) -> dict:
    _signal_group(rec["state"]["pid"], signal.SIGCONT)
    return {}


def _kill_start(run: RunCell, ref: NodeRef, spec: FaultSpec, fid: str) -> dict:
    pid = run.pid(ref.name)
    marker = RunFolder(run.run_dir).down_marker(ref.name)
    marker.write_text(fid + "\n")
    if not _signal_group(pid, signal.SIGKILL):
        marker.unlink(missing_ok=True)
        raise FaultError(f"{ref.name}: process {pid} is not running")
    end_t = time.monotonic() + 5
    while alive(pid) and time.monotonic() < end_t:
        time.sleep(0.01)
    return {"pid": pid}


def _kill_end(run: RunCell, rec: dict, final: bool) -> dict:
    folder = RunFolder(run.run_dir)
    if final:
        folder.down_marker(rec["node"]).unlink(missing_ok=True)
        return {"restarted": False}
    p = folder.respawn(rec["node"])
    return {"new_pid": p.pid}


def _impair_start(run: RunCell, ref: NodeRef, spec: FaultSpec, fid: str) -> dict:
    imp = spec.impairment
    assert imp is not None and ref.netns and ref.port and run.bridge_netns
    key = ref.node_id if ref.node_id is not None else ref.port  # a host: h<i>
    fns = f"{run.fault_netns_prefix}-f{key}"
    bport = f"fz{key}"
    cfg = {"node_netns": ref.netns, "bridge_netns": run.bridge_netns, "fault_netns": fns,
           "node_if": "epl0", "port": ref.port, "from_if": "fz1", "to_if": "fzb1",
           "impairment": asdict(imp), "counters": str(run.run_dir / f"relay-{fid}.json")}
    state = {"fault_netns": fns, "bridge_if": bport, "filters": [], "relay_pid": None,
             "counters": cfg["counters"]}
    try:
        _run(["ip", "netns", "add", fns])
        _run(["ip", "-n", ref.netns, "link", "add", "fz0", "type", "veth", "peer", "name",
              "fz1", "netns", fns])
        _run(["ip", "-n", run.bridge_netns, "link", "add", bport, "type", "veth", "peer",
              "name", "fzb1", "netns", fns])
        _run(["ip", "-n", ref.netns, "link", "set", "fz0", "up"])
        _run(["ip", "-n", run.bridge_netns, "link", "set", bport, "up"])
        _run(["ip", "-n", fns, "-batch", "-"], stdin="link set lo up\nlink set fz1 up\n"
             "link set fzb1 up\n")
        cfg_path = run.run_dir / f"relay-{fid}.cfg.json"
        cfg_path.write_text(json.dumps(cfg))
        with open(run.run_dir / f"relay-{fid}.log", "ab") as logf:
            relay = subprocess.Popen([sys.executable, "-m", "eplcell.fault", "relay",
                                      str(cfg_path)], stdout=logf, stderr=subprocess.STDOUT,
                                     start_new_session=True,
                                     cwd=str(Path(__file__).resolve().parent.parent))
        state["relay_pid"] = relay.pid
        _wait_ready(cfg["counters"], relay, run.run_dir / f"relay-{fid}.log")
        # divert: the node's egress (frames it sends), the port's egress (frames it gets)
        if imp.direction in ("from", "both"):
            _divert(ref.netns, "epl0", "fz0")
            state["filters"].append([ref.netns, "epl0"])
        if imp.direction in ("to", "both"):
            _divert(run.bridge_netns, ref.port, bport)
            state["filters"].append([run.bridge_netns, ref.port])
    except BaseException:
        _impair_teardown(state)
        raise
    return state


def _divert(netns: str, dev: str, to: str) -> None:
    lines = [f"qdisc add dev {dev} clsact"] + [
        f"filter add dev {dev} egress protocol 0x{p:04x} prio {i + 1} u32 match u32 0 0 "
        f"action mirred egress redirect dev {to}" for i, p in enumerate(DIVERTED_PROTOCOLS)]
    _run(["tc", "-n", netns, "-batch", "-"], stdin="\n".join(lines) + "\n")


def _wait_ready(path: str, proc: subprocess.Popen, log: Path) -> None:
    end_t = time.monotonic() + 15
    while time.monotonic() < end_t:
        with contextlib.suppress(OSError, ValueError):
            if json.loads(Path(path).read_text()).get("ready"):
                return
        if proc.poll() is not None:
            break
        time.sleep(0.02)
    tail = log.read_text(errors="replace").strip().splitlines()[-1:] if log.exists() else []
    raise FaultError(f"the link relay did not start: {tail[0] if tail else 'no output'}")


def _impair_teardown(state: dict) -> dict:
    for netns, dev in state.get("filters", []):
        _run(["tc", "-n", netns, "qdisc", "del", "dev", dev, "clsact"], check=False)
    counters: dict = {}
    pid = state.get("relay_pid")
    if pid:
        _signal_group(pid, signal.SIGTERM)
        end_t = time.monotonic() + 3
        while alive(pid) and time.monotonic() < end_t:
            time.sleep(0.01)
        _signal_group(pid, signal.SIGKILL)
        with contextlib.suppress(OSError, ValueError):
            counters = json.loads(Path(state["counters"]).read_text())
    # deleting the fault namespace removes both veth pairs (their peers go with them)
    _run(["ip", "netns", "delete", state["fault_netns"]], check=False)
    return counters


def _impair_end(run: RunCell, rec: dict, final: bool) -> dict:
    counters = _impair_teardown(rec["state"])
    return {"relay": {k: counters.get(k) for k in ("from", "to", "send_errors")}}


_START = {"impair": _impair_start, "link": _link_start, "stop": _stop_start, "kill": _kill_start}
_END = {"impair": _impair_end, "link": _link_end, "stop": _stop_end, "kill": _kill_end}


# -- what the cell did: figures per fault episode, from a capture -------------------------------
@dataclass(frozen=True)
class EpisodeFigures:
    """One fault of faults.log lined up with the segment capture (times CLOCK_REALTIME)."""

    id: str
    kind: str
    node: str
    node_id: int
    params: dict
    start_ns: int
    end_ns: int | None
    preq: int  # PReq the MN sent to the node while the fault lasted
    pres: int  # PRes of the node that entered the bridge meanwhile
    #: SoCs from the fault's start to the MN's NMTResetNode of the node (None: not dropped)
    detected_cycles: int | None
    detected_ms: float | None
    #: from the fault's end to the node's first OPERATIONAL PRes after its first reboot
    #: (0: it had rejoined before the end)
    recovered_ms: float | None
    drops: int = 0  # NMTResetNode the MN sent it meanwhile (each one a drop)

    @property
    def duration_s(self) -> float | None:
        return None if self.end_ns is None else (self.end_ns - self.start_ns) / 1e9

    def line(self) -> str:
        miss = 100 * (1 - self.pres / self.preq) if self.preq else 0.0
        det = ("not dropped" if self.detected_cycles is None else
               f"dropped after {self.detected_cycles} cycles ({self.detected_ms:.1f} ms), "
               f"{self.drops}x")
        rec = "" if self.recovered_ms is None else f", OPERATIONAL {self.recovered_ms:.0f} ms " \
                                                    "after the end"
        dur = "open" if self.duration_s is None else f"{self.duration_s:.2f} s"
        return (f"{self.kind:6s} {self.node} ({dur}): PRes {self.pres}/{self.preq} "
                f"({miss:.1f} % missing), {det}{rec}")


def episode_figures(capture: str | os.PathLike, log: list[dict[str, Any]], cycle_us: int,
                    settle_s: float = 1.0) -> list[EpisodeFigures]:
    """Per fault: PRes missing, cycles to the MN's reaction, time to OPERATIONAL again."""
    import numpy as np

    from epltools.analysis.capture import read_capture
    from epltools.analysis.link import locate
    from epltools.analysis.table import PREQ, PRES, SOC, build
    from epl.constants import NMTState

    tb = build(cap := read_capture(capture), locate(cap))
    ends = {r["id"]: r for r in log if r.get("event") == "end"}
    soc_t = tb.t[tb.mt == SOC]
    out = []
    for r in (r for r in log if r.get("event") == "start" and r.get("node_id") is not None):
        n, t0 = int(r["node_id"]), int(r["t_ns"])  # (a fault on a host has no POWERLINK slot)
        t1 = ends[r["id"]]["t_ns"] if r["id"] in ends else None
        hi = t1 if t1 is not None else int(tb.t[-1]) if len(tb.t) else t0
        win = (tb.t >= t0) & (tb.t <= hi)
        preq = int(np.count_nonzero(win & (tb.mt == PREQ) & (tb.dst == n)))
        pres = int(np.count_nonzero(win & (tb.mt == PRES) & (tb.src == n)))
        resets = [c.t_ns for c in tb.commands if c.command == "NMT_RESET_NODE"
                  and n in c.targets and t0 <= c.t_ns <= hi + int(settle_s * 1e9)]
        det_c = det_ms = rec_ms = None
        if resets:
            td = resets[0]
            det_c = int(np.count_nonzero((soc_t > t0) & (soc_t <= td)))
            det_ms = (td - t0) / 1e6
            # back: OPERATIONAL after it has shown a state other than OPERATIONAL (its reboot)
            # since it was first dropped; a stopped node's queued stale PRes do not count
            seen = (tb.src == n) & (tb.status >= 0) & (tb.t > td)
            op = tb.status == int(NMTState.OPERATIONAL)
            reboot = np.flatnonzero(seen & ~op)
            if len(reboot) and t1 is not None:
                ok = np.flatnonzero(seen & op & (tb.mt == PRES) & (tb.t > tb.t[reboot[0]]))
                if len(ok):
                    rec_ms = max(0.0, (int(tb.t[ok[0]]) - t1) / 1e6)
        out.append(EpisodeFigures(r["id"], r["kind"], r["node"], n, r.get("params", {}), t0, t1,
                                  preq, pres, det_c, det_ms, rec_ms, len(resets)))
    return out


# -- the link relay (its own process: python -m eplcell.fault relay CONFIG) ----------------------
@dataclass
class DirectionCounters:
    seen: int = 0
    passed: int = 0  # frames put back on the link (duplicates included)
    dropped: int = 0
    corrupted: int = 0
    duplicated: int = 0
    reordered: int = 0
    delayed: int = 0


@dataclass
class _Path:
    name: str
    rx: socket.socket
    tx: socket.socket
    counters: DirectionCounters = field(default_factory=DirectionCounters)


def _packet_socket(netns: str, ifname: str, proto: int) -> socket.socket:
    from epltools.netns import NETNS_DIR, enter_netns

    with enter_netns(os.path.join(NETNS_DIR, netns)):
        s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(proto))
        s.bind((ifname, proto))
    s.setblocking(False)
    with contextlib.suppress(OSError):
        s.setsockopt(socket.SOL_SOCKET, 33, 8 << 20)  # SO_RCVBUFFORCE
    return s


class Relay:
    """Applies one :class:`Impairment` to the frames diverted from a node's link."""

    def __init__(self, cfg: dict[str, Any]) -> None:
        self.cfg = cfg
        self.imp = Impairment(**cfg["impairment"])
        self.rng = random.Random(self.imp.seed)
        fns = cfg["fault_netns"]
        self.paths = [
            _Path("from", _packet_socket(fns, cfg["from_if"], ETH_P_ALL),
                  _packet_socket(cfg["node_netns"], cfg["node_if"], BYPASS_PROTOCOL)),
            _Path("to", _packet_socket(fns, cfg["to_if"], ETH_P_ALL),
                  _packet_socket(cfg["bridge_netns"], cfg["port"], BYPASS_PROTOCOL)),
        ]
        self.send_errors = 0
        self._heap: list[tuple[int, int, int, bytes]] = []
        self._seq = 0
        self._stop = False
        self._buf = bytearray(2048)

    def run(self) -> None:
        signal.signal(signal.SIGTERM, self._on_term)
        signal.signal(signal.SIGINT, self._on_term)
        self.write_counters(ready=True)
        by_fd = {p.rx.fileno(): i for i, p in enumerate(self.paths)}
        fds = list(by_fd)
        next_write = mono_ns() + 500_000_000
        watched = os.path.join("/run/netns", self.cfg["bridge_netns"])
        while not self._stop:
            now = mono_ns()
            timeout = 0.2 if not self._heap else max(0.0, (self._heap[0][0] - now) / 1e9)
            try:
                readable = select.select(fds, (), (), timeout)[0]
            except InterruptedError:
                continue
            for fd in readable:
                self._drain(by_fd[fd])
            self._send_due(mono_ns())
            if mono_ns() >= next_write:
                next_write += 500_000_000
                self.write_counters(ready=True)
                if not os.path.exists(watched):  # the cell is gone
                    break
        for _, _, i, frame in sorted(self._heap):  # what is still delayed leaves now
            self._send(i, frame)
        self._heap.clear()
        self.write_counters(ready=False, exited=True)

    def _on_term(self, *_: Any) -> None:
        self._stop = True

    def _drain(self, i: int) -> None:
        p = self.paths[i]
        imp, rnd = self.imp, self.rng.random
        while True:
            try:
                n, addr = p.rx.recvfrom_into(self._buf)
            except (BlockingIOError, InterruptedError):
                return
            if addr[2] == PACKET_OUTGOING:
                continue
            c = p.counters
            c.seen += 1
            if imp.loss and rnd() * 100 < imp.loss:
                c.dropped += 1
                continue
            frame = bytearray(self._buf[:n])
            if imp.corrupt and rnd() * 100 < imp.corrupt and n > ETH_HEADER_LEN:
                bit = self.rng.randrange((n - ETH_HEADER_LEN) * 8)
                frame[ETH_HEADER_LEN + bit // 8] ^= 1 << (bit % 8)
                c.corrupted += 1
            copies = 2 if imp.duplicate and rnd() * 100 < imp.duplicate else 1
            c.duplicated += copies - 1
            for _ in range(copies):
                delay_ms = imp.delay_ms
                if imp.jitter_ms:
                    delay_ms = max(0.0, delay_ms + self.rng.uniform(-imp.jitter_ms, imp.jitter_ms))
                if imp.reorder and rnd() * 100 < imp.reorder:
                    delay_ms = 0.0
                    c.reordered += 1
                if delay_ms <= 0:
                    self._send(i, bytes(frame))
                else:
                    c.delayed += 1
                    self._seq += 1
                    heapq.heappush(self._heap, (mono_ns() + int(delay_ms * 1e6), self._seq, i,
                                                bytes(frame)))

    def _send_due(self, now: int) -> None:
        heap = self._heap
        while heap and heap[0][0] <= now:
            _, _, i, frame = heapq.heappop(heap)
            self._send(i, frame)

    def _send(self, i: int, frame: bytes) -> None:
        p = self.paths[i]
        try:
            p.tx.send(frame)
            p.counters.passed += 1
        except OSError:  # e.g. the node's link is also down (ENETDOWN): lost, as on a wire
            self.send_errors += 1

    def write_counters(self, **extra: Any) -> None:
        data = {p.name: asdict(p.counters) for p in self.paths}
        data.update(send_errors=self.send_errors, t_ns=now_ns(), **extra)
        path = self.cfg["counters"]
        with open(path + ".tmp", "w") as f:
            json.dump(data, f)
        os.replace(path + ".tmp", path)


def _relay_main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] != "relay":
        print("usage: python -m eplcell.fault relay CONFIG.json", file=sys.stderr)
        return 2
    with contextlib.suppress(Exception):
        from epl.runtime.realtime import set_timer_slack

        set_timer_slack(1)
    # the relay stands in for a cable: it must not add the host's scheduling jitter (a late SoC
    # beyond LossOfSocTolerance counts as lost); without RT rights it runs as it is
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RELAY_RT_PRIORITY))
    Relay(json.loads(Path(argv[1]).read_text())).run()
    return 0


if __name__ == "__main__":
    sys.exit(_relay_main(sys.argv[1:]))
