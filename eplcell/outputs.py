"""What a run of the cell leaves when it ends: the self-score (``report.json`` and its picture),
``summary.json`` (every node's last status) and the end-of-run table of states."""
from __future__ import annotations

import json
from pathlib import Path

from eplcell.cell import SCORER_STOP_S, Cell


def final_states(cell: Cell) -> dict[str, str]:
    """Each appliance's last state: its NMT state, or for a host without one (the plant, the
    vision PC) how its process ended."""
    out = {}
    for name, st in cell.statuses().items():
        state = (st or {}).get("state")
        if state is None:
            p = cell.procs[name].popen
            code = p.poll()
            state = ("running" if code is None else "stopped" if code in (0, -15)
                     else f"exited with code {code}")
        out[name] = state
    return out


def write_outputs(cell: Cell, *, source: str | None, capture: str | None,
                  report_path: str | None) -> list[str]:
    """Write the report (with the plant), summary.json; return the lines to print."""
    lines = []
    run_dir = cell.run_dir
    if "plant" in cell.appliances:
        from eplcell import report as rep

        report, arrays = rep.build(run_dir, source=source or "event",
                                   cpu_percent=cell.final_cpu,
                                   capture=Path(capture) if capture else None)
        out = Path(report_path) if report_path else run_dir / "report.json"
        out.write_text(json.dumps(report, indent=2))
        rep.picture(out.with_suffix(".png"), report, arrays)
        lines += [rep.table(report), f"report: {out} (+ {out.with_suffix('.png').name})"]
        if cell.scorer_hung:
            lines.append(f"no score: the scorer did not stop within {SCORER_STOP_S:.0f} s of "
                         "being told and was killed (its threads' stacks are at the end of "
                         f"{run_dir / 'scorer.log'}); the tracking error and the data rates "
                         "above are missing or wrong")
    (run_dir / "summary.json").write_text(json.dumps(cell.statuses(), indent=2))
    lines.append("")
    lines += [f"{name:10s} {state}" for name, state in final_states(cell).items()]
    if capture:
        lines.append(f"capture: {capture}")
    return lines
