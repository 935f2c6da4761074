"""A node's status file: state and counters as JSON, written a few times a second from a side
thread (never from the cycle), atomically, so an orchestrator can show a live status line
without touching the cycle."""
from __future__ import annotations

import collections
import json
import os
import threading
from dataclasses import asdict, is_dataclass
from typing import Any, Callable

from epl.dll.cn import ControlledNode
from epl.dll.mn import ManagingNode


def jsonable(obj: Any) -> Any:
    if is_dataclass(obj):
        return {k: jsonable(v) for k, v in asdict(obj).items()}
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    return obj


class StatusWriter:
    """Writes a JSON status file every `period_s` from a side thread (never from the cycle).

    ``final``: the snapshot of the last write, at stop, if it differs from the live one (e.g.
    statistics over a whole run, too long to compute while the cycle needs the GIL).
    ``save_samples``: called at stop, before that write, with :func:`samples_path` of ``path``:
    an application's per-sample figures of the run (the self-score windows them)."""

    def __init__(self, path: str | None, snapshot: Callable[[], dict], period_s: float = 0.25,
                 final: Callable[[], dict] | None = None,
                 save_samples: Callable[[str], None] | None = None):
        self.path, self.snapshot, self.period = path, snapshot, period_s
        self.final = final
        self.save_samples = save_samples
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True) if path else None

    def start(self) -> None:
        if self._thread:
            self._thread.start()

    def _loop(self) -> None:
        while not self._stop.wait(self.period):
            self.write()

    def write(self, snapshot: Callable[[], dict] | None = None) -> None:
        if not self.path:
            return
        try:
            data = json.dumps((snapshot or self.snapshot)())
        except RuntimeError:  # a dict changed size under us: next time
            return
        tmp = f"{self.path}.tmp"
        with open(tmp, "w") as f:
            f.write(data)
        os.replace(tmp, self.path)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(2.0)  # its write and this last one share the temporary file
        if self.save_samples is not None and self.path:
            self.save_samples(samples_path(self.path))
        self.write(self.final)


def app_status_path(status_file: str | None) -> str | None:
    """Where a node's application writes its figures: ``<name>.app.json`` beside the node's
    ``<name>.status.json`` (any other name: its extension replaced); None without a status file."""
    if not status_file:
        return None
    if status_file.endswith(".status.json"):
        return status_file[:-len(".status.json")] + ".app.json"
    return os.path.splitext(status_file)[0] + ".app.json"


def samples_path(app_status: str) -> str:
    """Where an application saves a run's per-sample figures at its end:
    ``<name>.latency.npz`` beside its ``<name>.app.json``."""
    return os.path.splitext(app_status.removesuffix(".app.json"))[0] + ".latency.npz"


#: the most CNs whose PReq -> PRes summary one live MN snapshot computes anew (~20 µs each, with
#: the GIL the cycle needs); the others show their last one, so with N CNs a summary is at most
#: ceil(N / 16) snapshots old (the cell's 3 CNs: every one fresh each time)
SUMMARIES_PER_SNAPSHOT = 16


class MnStatus:
    """The MN's status snapshots: :meth:`live` for the status file four times a second, its
    PRes-latency summaries computed a bounded number of CNs at a time, round robin, so that its
    cost does not grow with the segment; :meth:`complete` with every summary computed (the
    run's last status, and :func:`mn_snapshot`)."""

    def __init__(self, mn: ManagingNode, per_snapshot: int = SUMMARIES_PER_SNAPSHOT) -> None:
        self.mn = mn
        self.per_snapshot = per_snapshot
        self._turn = collections.deque(mn.cns)
        self._summary: dict[int, dict] = {}

    def live(self) -> dict:
        self._summarise(min(self.per_snapshot, len(self._turn)))
        return self._snapshot()

    def complete(self) -> dict:
        self._summarise(len(self._turn))
        return self._snapshot()

    def _summarise(self, k: int) -> None:
        rings, turn = self.mn.pres_latency_ns, self._turn
        for _ in range(k):
            n = turn[0]
            turn.rotate(-1)
            self._summary[n] = rings[n].summary()

    def _snapshot(self) -> dict:
        mn, summary, rings = self.mn, self._summary, self.mn.pres_latency_ns
        for n in mn.cns:
            if n not in summary:  # not summarised yet: now, once
                summary[n] = rings[n].summary()
        return {
            "node": mn.node_id, "role": "mn", "state": mn.state.name,
            "counters": jsonable(mn.counters),
            "cns": {n: {"state": v.state.name, "boot": v.boot.name,
                        "pres_received": v.pres_received,
                        "pres_missed": v.pres_missed, "lost": v.lost_count,
                        "boot_step": mn.boot.cn[n].step.name,
                        "boot_attempt": mn.boot.cn[n].attempt,
                        "boot_timeouts": dict(mn.boot.cn[n].timeouts),
                        "error_signalling": mn.boot.cn[n].errsig.name,
                        "loss_pres_cumulative": v.loss_pres.cumulative,
                        "pres_latency_us": summary[n]}
                    for n, v in mn.cns.items()},
        }


def mn_snapshot(mn: ManagingNode) -> dict:
    """The MN's status with every CN's PRes-latency summary computed now."""
    return MnStatus(mn).complete()


def cn_snapshot(cn: ControlledNode) -> dict:
    c = cn.counters
    return {"node": cn.cfg.node_id, "role": "cn", "state": cn.state.name,
            "counters": {"preq_received": c.preq_received, "pres_sent": c.pres_sent,
                         "preq_stale": c.preq_stale, "soa_stale": c.soa_stale,
                         "soc_received": c.soc_received, "asnd_sent": c.asnd_sent,
                         "frames_undecodable": c.frames_undecodable, "resets": c.resets,
                         "loss_of_soc_cumulative": c.loss_of_soc.cumulative,
                         "loss_of_soc_signalled": c.loss_of_soc.signalled},
            "transport": jsonable(cn.t.counters)}
