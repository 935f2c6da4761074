"""What the cell did during each fault: faults.log lined up with the segment capture."""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any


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

