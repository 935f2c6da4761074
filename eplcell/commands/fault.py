"""`eplcell fault`: inject a fault into a running cell, undo it, list it, soak the cell.

Every fault is logged to ``faults.log`` in the run folder (see :mod:`eplcell.fault`). With
``--for S`` the command stays in the foreground and undoes the fault after S seconds, or at
Ctrl-C / SIGTERM; without it the fault stays until ``eplcell fault clear``.
"""
from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path
from typing import Any

import click

from eplcell import fault as F


def _run(run_dir: str | None) -> F.RunCell:
    from eplcell.run_folder import latest

    path = Path(run_dir) if run_dir else latest().path
    if not path.exists():
        raise click.UsageError(f"no cell at {path}: start one with `eplcell up` or give "
                               "--run-dir")
    try:
        return F.RunCell.load(path)
    except F.FaultError as exc:
        raise click.UsageError(str(exc)) from None


_run_dir = click.option("--run-dir", type=click.Path(file_okay=False), default=None,
                        help="run folder of the cell (default: the latest `eplcell up`)")
_for = click.option("--for", "for_s", type=click.FloatRange(min=0.01), default=None,
                    help="undo after this many seconds (stays in the foreground)")


def _apply(run: F.RunCell, spec: F.FaultSpec, for_s: float | None) -> None:
    try:
        rec = F.inject(run, spec)
    except F.FaultError as exc:
        raise click.UsageError(str(exc)) from None
    click.echo(f"{rec['id']}: {spec.kind} on {rec['node']} (node {rec['node_id']}) "
               f"{_describe(spec)}", err=True)
    if for_s is None:
        click.echo(f"stays until: eplcell fault clear {rec['node']}", err=True)
        return
    stop = {"flag": False}

    def _sig(*_: object) -> None:
        stop["flag"] = True

    old = signal.signal(signal.SIGTERM, _sig)
    end_t = time.monotonic() + for_s
    reason = "--for elapsed"
    try:
        while time.monotonic() < end_t and not stop["flag"]:
            time.sleep(min(0.05, max(0.0, end_t - time.monotonic())))
        if stop["flag"]:
            reason = "SIGTERM"
    except KeyboardInterrupt:
        reason = "Ctrl-C"
    finally:
        signal.signal(signal.SIGTERM, old)
        try:
            e = F.end(run, rec["id"], reason)
            click.echo(f"{rec['id']}: ended after {e['duration_s']:.3f} s ({reason})"
                       + _relay_note(e), err=True)
        except F.FaultError as exc:
            click.echo(f"{rec['id']}: {exc}", err=True)


def _describe(spec: F.FaultSpec) -> str:
    if spec.impairment is not None:
        return spec.impairment.describe()
    if spec.kind == "link":
        return f"down ({spec.link_how})"
    return ""


def _relay_note(e: dict[str, Any]) -> str:
    r = e.get("relay") or {}
    parts = [f"{d}: {c['dropped']}/{c['seen']} dropped" for d, c in r.items()
             if isinstance(c, dict) and c.get("seen")]
    return f" [{'; '.join(parts)}]" if parts else ""


def _impair_options(fn):
    for opt in reversed([
        click.option("--direction", type=click.Choice(["both", "from", "to"]), default="both",
                     show_default=True, help="from: frames the node sends; to: it receives"),
        click.option("--seed", type=int, default=None, help="repeatable random choices"),
    ]):
        fn = opt(fn)
    return fn


def _impair(run_dir, node, for_s, direction, seed, **values) -> None:
    run = _run(run_dir)
    try:
        imp = F.Impairment(direction=direction, seed=seed, **values)
    except F.FaultError as exc:
        raise click.BadParameter(str(exc)) from None
    _apply(run, F.FaultSpec("impair", node, imp), for_s)


@click.group()
def command() -> None:
    """Inject faults into a running cell (nodes by appliance name or node ID)."""


@command.command("impair")
@click.argument("node")
@click.option("--loss", type=click.FloatRange(0, 100), default=0.0, help="% of frames dropped")
@click.option("--delay", "delay_ms", type=click.FloatRange(0, 10_000), default=0.0, help="ms")
@click.option("--jitter", "jitter_ms", type=click.FloatRange(0, 10_000), default=0.0,
              help="± ms, uniform")
@click.option("--corrupt", type=click.FloatRange(0, 100), default=0.0,
              help="% of frames with one bit flipped")
@click.option("--duplicate", type=click.FloatRange(0, 100), default=0.0)
@click.option("--reorder", type=click.FloatRange(0, 100), default=0.0,
              help="% of frames sent without the delay (needs --delay)")
@_impair_options
@_for
@_run_dir
def impair_cmd(node, loss, delay_ms, jitter_ms, corrupt, duplicate, reorder, direction, seed,
               for_s, run_dir) -> None:
    """Impair NODE's link like netem: any mix of loss, delay/jitter, corruption, ..."""
    _impair(run_dir, node, for_s, direction, seed, loss=loss, delay_ms=delay_ms,
            jitter_ms=jitter_ms, corrupt=corrupt, duplicate=duplicate, reorder=reorder)


@command.command("loss")
@click.argument("node")
@click.argument("percent", type=click.FloatRange(0, 100))
@_impair_options
@_for
@_run_dir
def loss_cmd(node, percent, direction, seed, for_s, run_dir) -> None:
    """Drop PERCENT % of the frames on NODE's link."""
    _impair(run_dir, node, for_s, direction, seed, loss=percent)


@command.command("delay")
@click.argument("node")
@click.argument("ms", type=click.FloatRange(0, 10_000))
@click.option("--jitter", "jitter_ms", type=click.FloatRange(0, 10_000), default=0.0)
@_impair_options
@_for
@_run_dir
def delay_cmd(node, ms, jitter_ms, direction, seed, for_s, run_dir) -> None:
    """Delay the frames on NODE's link by MS ± jitter."""
    _impair(run_dir, node, for_s, direction, seed, delay_ms=ms, jitter_ms=jitter_ms)


@command.command("link")
@click.argument("node")
@click.option("--how", type=click.Choice(["carrier", "admin"]), default="carrier",
              show_default=True, help="carrier: the far end down (a pulled cable); admin: "
              "ip link set epl0 down in the node")
@_for
@_run_dir
def link_cmd(node, how, for_s, run_dir) -> None:
    """Pull NODE's cable (link down; up again at the end)."""
    _apply(_run(run_dir), F.FaultSpec("link", node, link_how=how), for_s)


@command.command("stop")
@click.argument("node")
@_for
@_run_dir
def stop_cmd(node, for_s, run_dir) -> None:
    """SIGSTOP NODE's appliance (a hung device); SIGCONT at the end."""
    _apply(_run(run_dir), F.FaultSpec("stop", node), for_s)


@command.command("kill")
@click.argument("node")
@_for
@_run_dir
def kill_cmd(node, for_s, run_dir) -> None:
    """SIGKILL NODE's appliance; started again from its argv at the end."""
    _apply(_run(run_dir), F.FaultSpec("kill", node), for_s)


@command.command("restart")
@click.argument("node")
@_run_dir
def restart_cmd(node, run_dir) -> None:
    """Kill NODE's appliance and start it again at once."""
    _apply(_run(run_dir), F.FaultSpec("kill", node), 0.01)


@command.command("clear")
@click.argument("node", required=False)
@_run_dir
def clear_cmd(node, run_dir) -> None:
    """Undo every active fault (of NODE only, if given)."""
    run = _run(run_dir)
    try:
        ended = F.clear(run, node)
    except F.FaultError as exc:
        raise click.UsageError(str(exc)) from None
    for e in ended:
        click.echo(f"{e['id']}: ended after {e['duration_s']:.3f} s" + _relay_note(e))
    if not ended:
        click.echo("no active faults")


@command.command("list")
@_run_dir
def list_cmd(run_dir) -> None:
    """Active faults, and which kinds this cell supports."""
    run = _run(run_dir)
    for a in F.active_faults(run):
        click.echo(f"{a['id']}  {a['kind']:6s} {a['node']} {json.dumps(a['params'])}")
    for kind in F.KINDS:
        why = F.unavailable(run, kind)
        click.echo(f"{kind:6s} {'available' if why is None else 'NOT available: ' + why}")


@command.command("figures")
@click.option("--capture", type=click.Path(exists=True, dir_okay=False), default=None,
              help="segment capture (default: the run folder's *.pcap)")
@click.option("--json", "as_json", is_flag=True)
@_run_dir
def figures_cmd(capture, as_json, run_dir) -> None:
    """What the cell did for each fault of faults.log: detected and recovered after ..."""
    from eplcell.fault import episode_figures

    run = _run(run_dir)
    if capture is None:
        pcaps = sorted(run.run_dir.glob("*.pcap"))
        if not pcaps:
            raise click.UsageError("no capture in the run folder: give --capture")
        capture = str(pcaps[0])
    rows = episode_figures(capture, F.read_log(run.run_dir), run.cycle_us)
    if as_json:
        click.echo(json.dumps([r.__dict__ for r in rows], indent=1))
        return
    for r in rows:
        click.echo(r.line())


@command.command("soak")
@click.option("--duration", type=click.FloatRange(min=1), default=600.0, show_default=True)
@click.option("--start", "start_cell", is_flag=True, help="start a cell of its own for the soak")
@click.option("--transport", type=click.Choice(["raw", "udp"]), default="raw", show_default=True)
@click.option("--cycle-us", type=click.IntRange(200, 100_000), default=1000, show_default=True)
@click.option("--out", type=click.Path(dir_okay=False), default=None,
              help="write samples and summary as JSON here")
@_run_dir
def soak_cmd(duration, start_cell, transport, cycle_us, out, run_dir) -> None:
    """Sample RSS/CPU of every appliance and the MN's counters once a second; summarise."""
    if start_cell:
        from eplcell.cell import Cell

        rd = run_dir or time.strftime("/tmp/eplcell/soak-%Y%m%d-%H%M%S")
        with Cell(rd, transport, cycle_us) as cell:
            time.sleep(3)  # boot
            result = soak(F.RunCell.load(cell.run_dir), duration)
    else:
        result = soak(_run(run_dir), duration)
    if out:
        Path(out).write_text(json.dumps(result, indent=1))
    click.echo(result["text"])
    sys.stdout.flush()


# -- soak: one sample a second of every appliance and of the MN's counters --------------------
def _sample(run: F.RunCell, procs: dict[str, Any]) -> dict[str, Any]:
    import psutil

    from eplcell.run_folder import RunFolder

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


def soak(run: F.RunCell, duration: float, period: float = 1.0) -> dict[str, Any]:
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


# -- campaign: the standard faults one after the other, lined up with a capture ---------------
def _campaign() -> list[tuple[str, F.FaultSpec, float]]:
    imp, spec = F.Impairment, F.FaultSpec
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


@command.command("campaign")
@click.option("--cycle-us", type=click.IntRange(200, 100_000), default=1000, show_default=True)
@click.option("--pres-timeout-us", type=click.IntRange(50, 100_000), default=None)
@click.option("--run-dir", type=click.Path(file_okay=False), default=None)
@click.option("--out", type=click.Path(dir_okay=False), default=None, help="figures as JSON")
def campaign_cmd(cycle_us, pres_timeout_us, run_dir, out) -> None:
    """Start a raw cell with a capture, inject the standard faults one by one, print a table
    of what the cell did (markdown)."""
    from eplcell.cell import Cell, can_use_netns

    why = can_use_netns()
    if why:
        raise click.UsageError(f"campaign needs a --transport raw cell: {why}")
    rd = Path(run_dir or time.strftime("/tmp/eplcell/campaign-%Y%m%d-%H%M%S"))
    extra = {"mn_panel": ["--pres-timeout-us", str(pres_timeout_us)]} if pres_timeout_us else {}
    notes = {}
    with Cell(str(rd), "raw", cycle_us, capture=str(rd / "seg.pcap"), extra_args=extra) as cell:
        run = F.RunCell.load(cell.run_dir)

        def settled(timeout: float) -> bool:
            end_t = time.monotonic() + timeout
            while time.monotonic() < end_t:
                st = cell.statuses()
                if all(s and s["state"] == "OPERATIONAL" for s in st.values()):
                    return True
                time.sleep(0.1)
            return False

        settled(30)
        for label, spec, dur in _campaign():
            time.sleep(2)
            settled(30)
            before = (cell.statuses()["mn_panel"] or {}).get("cns", {})
            rec = F.inject(run, spec)
            time.sleep(dur)
            F.end(run, rec["id"])
            ok = settled(30)
            after = (cell.statuses()["mn_panel"] or {}).get("cns", {})
            nid = str(rec["node_id"])
            mn_missed = (after.get(nid, {}).get("pres_missed", 0)
                         - before.get(nid, {}).get("pres_missed", 0))
            dead = [p.name for p in cell.failed()]
            notes[rec["id"]] = (label, ok, dead, mn_missed)
            click.echo(f"{label}: {'back to OPERATIONAL' if ok else 'NOT back in 30 s'}"
                       + (f"; exited: {', '.join(dead)}" if dead else ""), err=True)
            for name in dead:  # the finding is noted; start it again for the next fault
                cell.spawn(name)
        time.sleep(2)
    rows = F.episode_figures(rd / "seg.pcap", F.read_log(rd), cycle_us)
    lines = ["| fault | PRes at the bridge / PReq | PRes missed (MN) | dropped by the MN after "
             "(times) | OPERATIONAL again after the end | note |", "|---|---|---|---|---|---|"]
    data = []
    for r in rows:
        label, ok, dead, mn_missed = notes.get(r.id, (r.id, True, [], 0))
        det = "not dropped" if r.detected_cycles is None else \
            f"{r.detected_cycles} cycles ({r.detected_ms:.0f} ms) ({r.drops}x)"
        rec_ms = "—" if r.recovered_ms is None else f"{r.recovered_ms:.0f} ms"
        note = ("; ".join([*(["not back in 30 s"] if not ok else []),
                           *([f"{', '.join(dead)} exited"] if dead else [])]))
        lines.append(f"| {label} ({r.duration_s:.1f} s) | {r.pres}/{r.preq} | {mn_missed} | "
                     f"{det} | {rec_ms} | {note} |")
        data.append({**r.__dict__, "label": label, "back": ok, "exited": dead,
                     "mn_pres_missed": mn_missed})
    if out:
        Path(out).write_text(json.dumps(data, indent=1))
    click.echo("\n".join(lines))
