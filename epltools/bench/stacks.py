"""`eplcell bench stacks`: the bare stacks, ours and openPOWERLINK's, in the same run.

Each stack runs an MN and three bare CNs (nodes 1, 32 and 110: openPOWERLINK's demo network)
on a fresh segment of network namespaces, at the same cycle, for the same time, one stack after
the other; the segment is captured. For each: CPU per process (% of one core, over the run),
PReq -> PRes per CN (from the capture, kernel stamps), SoC jitter and cycles skipped or missing,
PRes missed and CN drops. Ours are ``python -m epltools.bare_node mn|cn``; openPOWERLINK's are
its Linux pcap demos (``demo_mn_console`` with its ``mnobd.cdc``, its cycle rewritten, and
``demo_cn_console -n N``), built by the user from its public sources (docs/interop.md): give
their folder with ``--opl-bin``. Without it only ours run.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import click

NODES = (1, 32, 110)


def _cpu(pids: dict[str, int]) -> dict[str, float]:
    """CPU seconds so far of each named process and its children (an unshare/sh wrapper's
    demo runs as its child)."""
    import psutil

    out = {}
    for name, pid in pids.items():
        try:
            p = psutil.Process(pid)
            procs = [p, *p.children(recursive=True)]
            out[name] = sum(sum(q.cpu_times()[:2]) for q in procs)
        except psutil.NoSuchProcess:
            out[name] = 0.0
    return out


def _figures(pcap: Path, cycle_us: int) -> dict:
    from epltools.analysis import analyse

    rep = analyse(str(pcap), cycle_us=cycle_us).to_json()
    nodes = rep.get("nodes", {})
    return {"cycles": rep.get("cycles"), "skipped_cycles": rep.get("skipped_cycles"),
            "jitter_us": rep.get("jitter_us"),
            "pres_us": {n: (v.get("pres_latency_us") or {}) for n, v in nodes.items()
                        if n != "240"},
            "missed_pres": {n: v.get("missed_pres") for n, v in nodes.items() if n != "240"}}


def run_stack(which: str, cycle_us: int, seconds: float, work: Path, opl_bin: Path | None,
              rt: bool, tree: Path | None = None) -> dict:
    """One stack on a fresh segment: its figures as a dict. ``tree``: an eplcell checkout to
    run instead of this one (an earlier version, for a before/after in the same run)."""
    from eplcell.cell import CaptureThread
    from epltools.interop import _oplk
    from epltools.netns import NODE_IFNAME, Segment

    work.mkdir(parents=True, exist_ok=True)
    pcap = work / f"{which}.pcap"
    root = tree or Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=str(root))
    # a checkout from before epltools ran its bare nodes as `python -m epl.node`
    bare = "epltools.bare_node" if (root / "epltools" / "bare_node.py").exists() else "epl.node"
    pids: dict[str, int] = {}
    procs = []
    with Segment((240, *NODES), prefix="eplstk") as seg:
        cap = CaptureThread(seg.capture(), str(pcap))
        cap.start()
        if which != "openpowerlink":
            common = ["--transport", "raw", "--iface", NODE_IFNAME, "--cycle-us", str(cycle_us),
                      "--duration", str(seconds + 3)] + (["--rt"] if rt else [])
            py = [sys.executable, "-m", bare]
            for n in NODES:
                p = seg.popen(n, [*py, "cn", "--node-id", str(n), *common], env=env,
                              cwd=str(root), stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
                procs.append(p)
                pids[f"cn{n}"] = p.pid
            time.sleep(1.0)
            p = seg.popen(240, [*py, "mn", "--cns", ",".join(map(str, NODES)), "--status-file",
                                str(work / "mn.status.json"), *common], env=env,
                          cwd=str(root), stdout=(work / "mn.log").open("w"),
                          stderr=subprocess.STDOUT)
            procs.append(p)
            pids["mn"] = p.pid
        else:
            assert opl_bin is not None
            _opl_cdc(opl_bin / "demo_mn_console" / "mnobd.cdc", cycle_us, work / "mnobd.cdc")
            for n in NODES:
                p = _oplk(seg, n, opl_bin / "demo_cn_console" / "demo_cn_console",
                          ["-n", str(n), "-d", NODE_IFNAME], work, seconds + 6,
                          work / f"cn{n}.log")
                procs.append(p)
                pids[f"cn{n}"] = p.pid
            time.sleep(1.0)
            p = _oplk(seg, 240, opl_bin / "demo_mn_console" / "demo_mn_console",
                      ["-d", NODE_IFNAME, "-c", "mnobd.cdc"], work, seconds + 3, work / "mn.log")
            procs.append(p)
            pids["mn"] = p.pid
        time.sleep(2.0)  # boot
        c0, t0 = _cpu(pids), time.monotonic()
        time.sleep(seconds)
        c1, t1 = _cpu(pids), time.monotonic()
        for p in procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
        cap.stop()
    out = {"stack": which, "cycle_us": cycle_us, "seconds": seconds, "rt": rt,
           "cpu_percent": {k: round(100 * (c1[k] - c0[k]) / (t1 - t0), 1) for k in pids},
           "frames": cap.frames, **_figures(pcap, cycle_us), "capture": str(pcap),
           "load_average": round(os.getloadavg()[0], 2)}
    if which != "openpowerlink":
        try:
            mn = json.loads((work / "mn.status.json").read_text())
            out["cn_drops"] = {n: v["lost"] for n, v in mn["cns"].items()}
        except (OSError, ValueError, KeyError):
            pass
    return out


def _opl_cdc(src: Path, cycle_us: int, dst: Path) -> None:
    """openPOWERLINK's demo CDC with NMT_CycleLen_U32 (0x1006) set to `cycle_us`, for the MN
    and in each CN's DCF."""
    from epl import cdc

    entries = []
    for index, sub, data in cdc.decode(src.read_bytes()):
        if index == 0x1006:
            data = cycle_us.to_bytes(4, "little")
        elif index == 0x1F22 and data:
            dcf = [(i, s, cycle_us.to_bytes(4, "little") if i == 0x1006 else d)
                   for i, s, d in cdc.decode(data)]
            data = cdc.encode(dcf)
        entries.append((index, sub, data))
    dst.write_bytes(cdc.encode(entries))


@click.command("stacks")
@click.option("--cycle-us", type=click.IntRange(200, 100_000), default=1000, show_default=True)
@click.option("--seconds", type=click.FloatRange(min=2), default=20, show_default=True)
@click.option("--opl-bin", type=click.Path(file_okay=False, exists=True), default=None,
              help="openPOWERLINK's bin/linux/x86_64 (demo_mn_console/, demo_cn_console/)")
@click.option("--rt/--no-rt", default=True, show_default=True,
              help="our nodes with SCHED_FIFO (openPOWERLINK's demos set their own priority)")
@click.option("--baseline", type=click.Path(file_okay=False, exists=True), default=None,
              help="also run the bare nodes of this eplcell checkout (an earlier version)")
@click.option("--json", "as_json", is_flag=True)
@click.option("--keep", type=click.Path(file_okay=False), default=None,
              help="keep the captures and logs here")
def command(cycle_us: int, seconds: float, opl_bin: str | None, rt: bool,
            baseline: str | None, as_json: bool, keep: str | None) -> None:
    """Our bare MN + 3 CNs, then openPOWERLINK's, on the same segment set-up: CPU, PRes, jitter."""
    from eplcell.cell import can_use_netns

    why = can_use_netns()
    if why:
        raise click.ClickException(f"the stacks benchmark runs in namespaces: {why}")
    work = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="eplcell-stacks-"))
    rows = []
    if baseline:
        rows.append(run_stack("baseline", cycle_us, seconds, work / "baseline", None, rt,
                              Path(baseline).resolve()))
    rows.append(run_stack("eplcell", cycle_us, seconds, work / "eplcell", None, rt))
    if opl_bin:
        rows.append(run_stack("openpowerlink", cycle_us, seconds, work / "openpowerlink",
                              Path(opl_bin), rt))
    if as_json:
        click.echo(json.dumps(rows, indent=1))
        return
    for r in rows:
        cpu = ", ".join(f"{k} {v:.0f}" for k, v in r["cpu_percent"].items())
        pres = ", ".join(f"{n}: {v.get('p50', 0):.0f}/{v.get('p99', 0):.0f}"
                         for n, v in r["pres_us"].items())
        j = r.get("jitter_us") or {}
        click.echo(f"{r['stack']:14s} CPU % {cpu}; PRes p50/p99 µs {pres}; SoC jitter p99 "
                   f"{j.get('p99', float('nan')):.0f} µs; {r['skipped_cycles']} of "
                   f"{r['cycles']} cycles skipped; load {r['load_average']}")
