"""The fault kinds: what each one is (data) and how it starts and ends on a running cell.

- ``impair``: loss, delay and jitter, corruption, duplication, reordering on the node's link,
  with netem's meaning (independent per frame; uniform jitter; reordered frames skip the delay;
  corruption flips one bit, here inside the POWERLINK part so the frame still arrives).
  This kernel has no ``sch_netem`` (CONFIG_NET_SCH_NETEM unset, no modules), so the link is
  *diverted* instead: tc ``clsact`` + ``u32`` + ``mirred`` (all built in) redirect the node's
  outgoing frames (egress of ``epl0``) and the frames the bridge sends it (egress of its bridge
  port ``n<N>``) through a veth pair into a fault namespace, where the relay
  (:mod:`eplcell.faults.relay`) applies the impairment and puts the frames back on the same
  devices with ``skb->protocol`` = 0x88B5, which the per-protocol filters do not match. No
  device moves namespace (a move costs ~20 ms, enough to drop a CN), and the segment capture,
  which sees each frame as it enters the bridge, still sees exactly what crossed the impaired
  link.
- ``link``: a pulled cable. ``carrier`` (default): the bridge end of the node's veth goes down,
  so ``epl0`` stays up with no carrier, as with a real cable pulled. ``admin``: ``ip link set
  epl0 down`` in the node's namespace; the node's raw transport counts the ENETDOWN it then
  gets and carries on.
- ``stop``: SIGSTOP of the appliance's process group (SIGCONT ends it): a hung device.
- ``kill``: SIGKILL of its process group; the end starts it again from ``<name>.argv.json``.

Impair and link need a ``--transport raw`` cell (namespaces); over UDP on loopback there is no
per-node link to act on, and only stop and kill are available.
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from eplcell.faults.errors import FaultError
from eplcell.faults.target import NodeRef, RunCell
from eplcell.run_folder import RunFolder, alive

KINDS = ("impair", "link", "stop", "kill")
LINK_KINDS = frozenset({"impair", "link"})
#: EtherTypes diverted through the relay: POWERLINK, and IPv4/ARP for traffic on the segment
DIVERTED_PROTOCOLS = (0x88AB, 0x0800, 0x0806)


def _percent() -> Any:
    """A share of the frames, 0..100 %."""
    return field(default=0.0, metadata={"unit": "%", "max": 100.0})


def _millis() -> Any:
    """A time, 0..10 000 ms."""
    return field(default=0.0, metadata={"unit": "ms", "max": 10_000.0})


@dataclass(frozen=True)
class Impairment:
    """netem-like link impairment; each figure has its unit and range in its field."""

    #: frames dropped, each on its own
    loss: float = _percent()
    #: every frame held this long, ± a uniform jitter
    delay_ms: float = _millis()
    jitter_ms: float = _millis()
    #: frames with one bit flipped in their POWERLINK part
    corrupt: float = _percent()
    #: frames sent twice
    duplicate: float = _percent()
    #: frames sent at once, overtaking the delayed ones (needs a delay)
    reorder: float = _percent()
    #: "from": frames the node sends; "to": frames it receives; "both"
    direction: str = "both"
    #: seeds the random choices (None: a new run each time)
    seed: int | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            if "unit" in f.metadata and not 0.0 <= getattr(self, f.name) <= f.metadata["max"]:
                raise FaultError(f"{f.name} must be 0..{f.metadata['max']:g} "
                                 f"{f.metadata['unit']}, got {getattr(self, f.name)}")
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


# -- how each kind starts and ends -------------------------------------------------------------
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
            relay = subprocess.Popen([sys.executable, "-m", "eplcell.faults.relay",
                                      str(cfg_path)], stdout=logf, stderr=subprocess.STDOUT,
                                     start_new_session=True,
                                     cwd=str(Path(__file__).resolve().parents[2]))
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


START = {"impair": _impair_start, "link": _link_start, "stop": _stop_start, "kill": _kill_start}
END = {"impair": _impair_end, "link": _link_end, "stop": _stop_end, "kill": _kill_end}
