"""The campaign: the standard faults one after the other on a raw cell of its own, each lined up
with the segment capture, as one markdown table (docs/bench_faults.md)."""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from eplcell.faults.analysis import episode_figures
from eplcell.faults.kinds import FaultSpec, Impairment
from eplcell.faults.registry import end, inject, read_log
from eplcell.faults.target import RunCell


def standard_faults() -> list[tuple[str, FaultSpec, float]]:
    """(label, fault, seconds) in the order the campaign injects them."""
    imp, spec = Impairment, FaultSpec
    return [
        ("5 % loss, drive link", spec("impair", "cn_drive", imp(loss=5, seed=1)), 10.0),
        ("20 % loss, drive link", spec("impair", "cn_drive", imp(loss=20, seed=2)), 5.0),
        ("delay 1 ms ± 0.5 ms, drive link", spec("impair", "cn_drive",
                                                 imp(delay_ms=1, jitter_ms=0.5, seed=3)), 5.0),
        ("5 % corruption, drive link", spec("impair", "cn_drive", imp(corrupt=5, seed=4)), 5.0),
        ("10 % duplication, I/O link", spec("impair", "cn_io", imp(duplicate=10, seed=5)), 5.0),
        ("25 % reorder (0.3 ms delay), I/O link",
         spec("impair", "cn_io", imp(delay_ms=0.3, reorder=25, seed=6)), 5.0),
        ("cable pulled (carrier), camera", spec("link", "cn_camera"), 2.0),
        ("SIGSTOP 1 s, I/O", spec("stop", "cn_io"), 1.0),
        ("kill, restart after 2 s, drive", spec("kill", "cn_drive"), 2.0),
        ("ip link set epl0 down (admin), camera", spec("link", "cn_camera", link_how="admin"),
         2.0),
    ]


@dataclass(frozen=True)
class CampaignResult:
    table: str  # markdown
    rows: list[dict[str, Any]]


def run_campaign(run_dir: Path, cycle_us: int, pres_timeout_us: int | None = None, *,
                 say: Callable[[str], None] = print) -> CampaignResult:
    """Start a raw cell with a capture, inject :func:`standard_faults` one by one (each after
    the cell has settled), then line each one up with the capture. An appliance that exited
    is noted and started again for the next fault."""
    from eplcell.cell import Cell

    extra = {"mn_panel": ["--pres-timeout-us", str(pres_timeout_us)]} if pres_timeout_us else {}
    notes: dict[str, tuple[str, bool, list[str], int]] = {}
    with Cell(str(run_dir), "raw", cycle_us, capture=str(run_dir / "seg.pcap"),
              extra_args=extra) as cell:
        run = RunCell.load(cell.run_dir)

        def settled(timeout: float) -> bool:
            end_t = time.monotonic() + timeout
            while time.monotonic() < end_t:
                st = cell.statuses()
                if all(s and s["state"] == "OPERATIONAL" for s in st.values()):
                    return True
                time.sleep(0.1)
            return False

        settled(30)
        for label, spec, dur in standard_faults():
            time.sleep(2)
            settled(30)
            before = (cell.statuses()["mn_panel"] or {}).get("cns", {})
            rec = inject(run, spec)
            time.sleep(dur)
            end(run, rec["id"])
            ok = settled(30)
            after = (cell.statuses()["mn_panel"] or {}).get("cns", {})
            nid = str(rec["node_id"])
            mn_missed = (after.get(nid, {}).get("pres_missed", 0)
                         - before.get(nid, {}).get("pres_missed", 0))
            dead = [p.name for p in cell.failed()]
            notes[rec["id"]] = (label, ok, dead, mn_missed)
            say(f"{label}: {'back to OPERATIONAL' if ok else 'NOT back in 30 s'}"
                + (f"; exited: {', '.join(dead)}" if dead else ""))
            for name in dead:  # the finding is noted; start it again for the next fault
                cell.spawn(name)
        time.sleep(2)
    return _table(episode_figures(run_dir / "seg.pcap", read_log(run_dir), cycle_us), notes)


def _table(figures: list, notes: dict[str, tuple[str, bool, list[str], int]]) -> CampaignResult:
    lines = ["| fault | PRes at the bridge / PReq | PRes missed (MN) | dropped by the MN after "
             "(times) | OPERATIONAL again after the end | note |", "|---|---|---|---|---|---|"]
    rows = []
    for r in figures:
        label, ok, dead, mn_missed = notes.get(r.id, (r.id, True, [], 0))
        det = "not dropped" if r.detected_cycles is None else \
            f"{r.detected_cycles} cycles ({r.detected_ms:.0f} ms) ({r.drops}x)"
        rec_ms = "—" if r.recovered_ms is None else f"{r.recovered_ms:.0f} ms"
        note = ("; ".join([*(["not back in 30 s"] if not ok else []),
                           *([f"{', '.join(dead)} exited"] if dead else [])]))
        lines.append(f"| {label} ({r.duration_s:.1f} s) | {r.pres}/{r.preq} | {mn_missed} | "
                     f"{det} | {rec_ms} | {note} |")
        rows.append({**r.__dict__, "label": label, "back": ok, "exited": dead,
                     "mn_pres_missed": mn_missed})
    return CampaignResult("\n".join(lines), rows)
