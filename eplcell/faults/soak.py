"""The soak: one sample a second of every appliance (RSS, CPU, state) and of the MN's counters,
summarised as memory growth, missed-cycle bursts and state changes."""
from __future__ import annotations

import json
import time
from typing import Any

from eplcell.faults.target import RunCell
from eplcell.run_folder import RunFolder


def _sample(run: RunCell, procs: dict[str, Any]) -> dict[str, Any]:
    import psutil

    s: dict[str, Any] = {"t": time.time(), "rss": {}, "cpu": {}, "state": {}}
    for name in run.nodes:
        pid = RunFolder(run.run_dir).read_pid(name)
        p = procs.get(name)
        if pid is not None and (p is None or p.pid != pid):
            try:
                p = procs[name] = psutil.Process(pid)
                p.cpu_percent(None)
            except psutil.Error:
                procs.pop(name, None)
                p = None
        try:
            if p is not None:
                s["rss"][name] = p.memory_info().rss
                s["cpu"][name] = p.cpu_percent(None)
        except psutil.Error:
            procs.pop(name, None)
        try:
            st = json.loads((run.run_dir / f"{name}.status.json").read_text())
        except (OSError, ValueError):
            continue
        s["state"][name] = st.get("state")
        if st.get("role") == "mn":
            s["mn"] = {"cycles": st["counters"]["cycles"],
                       "skipped": st["counters"]["cycles_skipped"],
                       "cns": {n: {"missed": c["pres_missed"], "lost": c["lost"],
                                   "state": c["state"]} for n, c in st["cns"].items()}}
    return s


def soak(run: RunCell, duration: float, period: float = 1.0) -> dict[str, Any]:
    """Sample for `duration` s, then summarise memory growth, missed-cycle bursts, state changes."""
    procs: dict[str, Any] = {}
    samples = []
    t_end = time.monotonic() + duration
    nxt = time.monotonic()
    while time.monotonic() < t_end:
        samples.append(_sample(run, procs))
        nxt += period
        time.sleep(max(0.0, nxt - time.monotonic()))
    return {"samples": samples, **summarise(samples, run.cycle_us)}


def _runs(flags: list[bool]) -> list[int]:
    """Lengths of the runs of True."""
    out, n = [], 0
    for f in flags + [False]:
        if f:
            n += 1
        elif n:
            out.append(n)
            n = 0
    return out


def summarise(samples: list[dict[str, Any]], cycle_us: int) -> dict[str, Any]:
    import numpy as np

    t0 = samples[0]["t"]
    mem, cpu = {}, {}
    names = sorted({n for s in samples for n in s["rss"]})
    for name in names:
        pts = [(s["t"] - t0, s["rss"][name]) for s in samples if name in s["rss"]]
        t = np.array([p[0] for p in pts])
        r = np.array([p[1] for p in pts]) / 2**20
        k = max(1, min(60, len(r) // 4))
        slope = float(np.polyfit(t, r, 1)[0] * 3600) if len(r) > 2 and np.ptp(t) > 0 else 0.0
        mem[name] = {"start_mib": float(np.median(r[:k])), "end_mib": float(np.median(r[-k:])),
                     "max_mib": float(r.max()), "slope_mib_per_h": slope}
        c = np.array([s["cpu"][name] for s in samples[1:] if name in s["cpu"]] or [0.0])
        cpu[name] = {"mean_pct": float(c.mean()), "p95_pct": float(np.percentile(c, 95))}
    mns = [s["mn"] for s in samples if "mn" in s]
    missed: dict[str, Any] = {}
    skipped: dict[str, Any] = {}
    if len(mns) > 1:
        for n in sorted(mns[-1]["cns"], key=int):
            m = np.diff([x["cns"].get(n, {}).get("missed", 0) for x in mns])
            bursts = _runs([bool(v > 0) for v in m])
            missed[n] = {"total": int(m.sum()), "seconds_with_misses": int((m > 0).sum()),
                         "max_per_second": int(m.max(initial=0)), "bursts": len(bursts),
                         "longest_burst_s": max(bursts, default=0),
                         "lost": int(mns[-1]["cns"][n]["lost"] - mns[0]["cns"][n]["lost"])}
        k = np.diff([x["skipped"] for x in mns])
        cyc = np.diff([x["cycles"] for x in mns])
        bursts = _runs([bool(v > 0) for v in k])
        skipped = {"total": int(k.sum()), "cycles": int(cyc.sum()),
                   "seconds_with_skips": int((k > 0).sum()), "max_per_second": int(k.max(initial=0)),
                   "bursts": len(bursts), "longest_burst_s": max(bursts, default=0)}
    changes = []
    prev: dict[str, Any] = {}
    for s in samples:
        cur = {name: st for name, st in s["state"].items()}
        for n, c in s.get("mn", {}).get("cns", {}).items():
            cur[f"mn view of CN {n}"] = c["state"]
        for k_, v in cur.items():
            if k_ in prev and prev[k_] != v:
                changes.append({"t_s": round(s["t"] - t0, 1), "who": k_, "from": prev[k_], "to": v})
        prev.update(cur)
    dur = samples[-1]["t"] - t0
    lines = [f"soak: {len(samples)} samples over {dur:.0f} s, cycle {cycle_us} us"]
    for name in names:
        m, c = mem[name], cpu[name]
        lines.append(f"  {name:10s} RSS {m['start_mib']:.1f} -> {m['end_mib']:.1f} MiB "
                     f"(max {m['max_mib']:.1f}, {m['slope_mib_per_h']:+.2f} MiB/h)  CPU mean "
                     f"{c['mean_pct']:.0f} % p95 {c['p95_pct']:.0f} %")
    if skipped:
        lines.append(f"  MN cycles {skipped['cycles']}, skipped {skipped['total']} in "
                     f"{skipped['seconds_with_skips']} s ({skipped['bursts']} bursts, longest "
                     f"{skipped['longest_burst_s']} s, max {skipped['max_per_second']}/s)")
    for n, m in missed.items():
        lines.append(f"  CN {n}: PRes missed {m['total']} in {m['seconds_with_misses']} s "
                     f"({m['bursts']} bursts, longest {m['longest_burst_s']} s, max "
                     f"{m['max_per_second']}/s), dropped by the MN {m['lost']} times")
    lines.append(f"  state changes: {len(changes)}")
    for ch in changes[:20]:
        lines.append(f"    {ch['t_s']:7.1f} s {ch['who']}: {ch['from']} -> {ch['to']}")
    return {"memory": mem, "cpu": cpu, "missed": missed, "skipped": skipped,
            "state_changes": changes, "duration_s": dur, "text": "\n".join(lines)}

