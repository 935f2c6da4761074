"""`eplcell bench scale`: how the MN's cost grows with the number of CNs (docs/BENCHMARKS.md,
"Scale").

For each N of ``--cns`` the bare MN (``python -m epltools.bare_node mn``, its own namespace)
runs with a CN swarm of nodes 1..N (``python -m epltools.swarm``: one process, one veth and MAC
per CN, :mod:`epltools.swarm`) on one bridge, over raw Ethernet (or POWERLINK/UDP on loopback).
Every run boots the N CNs through the MN's NMT and SDO first; its boot time is measured from
the swarm's side (the MN's first IdentRequest to the moment all N are OPERATIONAL).

* **Cost**, at ``--cycle-us`` (default: 150 µs per CN, at least 1 ms, a cycle every N holds):
  over ``--measure-s`` in steady state, the MN's CPU time / cycles run (µs per cycle) and that
  / N (µs per CN per cycle); the swarm's the same; the MN's PReq→PRes times (its own stamps,
  the last 4096 per CN: median over the CNs of each CN's p50, worst CN's p99); CPU of both as %
  of a core. The samples are taken as the MN's status file is rewritten (4 times a second), so
  the CPU and the cycle counters belong to the same moment.
* **Shortest cycle held**: probes of ``--probe-s`` each, from N × 60 µs (at least 200 µs)
  upwards by 25 % steps, then halved between the last failure and the first success down to
  ``--resolution-us``. A cycle *holds* when, booted within the boot timeout, the run has
  **0 CN drops** (the MN's loss-of-PRes resets, boot included) and **≤ 1 % of its cycles
  skipped** in the probe window. A probe that fails by chance (a loaded host) makes the figure
  larger, never smaller.
* **Growth**: least-squares lines over N of the MN's µs per cycle (the slope is its µs per CN
  per cycle, the intercept the fixed cost of a cycle), of the shortest cycle and of the boot
  time, with r²; ``--plot`` draws them.

The MN's µs per cycle is split into user and system time (the kernel's part includes the
veths' and the bridge's delivery of the MN's frames, which a real segment's switch would do);
and the engine's bookkeeping that grows with N is measured in-process without I/O
(``bookkeeping_us``: the boot-up's step, the asynchronous scheduler, the status snapshot that
the MN's status thread takes four times a second).
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import click

ROOT = Path(__file__).resolve().parents[2]
#: where the shortest-cycle search starts, per CN (a PReq/PRes round trip is ~40-100 µs here)
START_US_PER_CN = 60
#: the cost measurement's default cycle, per CN (lax: every N holds it on the quiet machine)
COST_US_PER_CN = 150
MIN_CYCLE_US, MAX_CYCLE_US = 200, 100_000
SEARCH_STEP = 1.25


@dataclass(frozen=True)
class Criteria:
    """When a cycle *holds* (written into every result)."""

    max_drops: int = 0
    max_skipped_fraction: float = 0.01


@dataclass
class Run:
    """One run of the MN with N swarm CNs at one cycle: boot, then a measured window."""

    n: int
    cycle_us: int
    booted: bool = False
    boot_s: float | None = None
    boot_cycles: float | None = None
    window_s: float = 0.0
    cycles: int = 0
    skipped: int = 0
    skipped_fraction: float = 0.0
    #: the MN's loss-of-PRes drops over the whole run (boot included)
    drops: int = 0
    missed_pres: int = 0
    preq_stale: int = 0
    mn_cpu_percent: float = 0.0
    swarm_cpu_percent: float = 0.0
    mn_us_per_cycle: float = 0.0
    #: of which in the kernel: the MN's sends, and the veths' and bridge's delivery of its
    #: frames to every port they reach (run in the sender's context), its wake-ups
    mn_system_us_per_cycle: float = 0.0
    mn_us_per_cn_cycle: float = 0.0
    swarm_us_per_cn_cycle: float = 0.0
    pres_p50_us: float = 0.0
    pres_p99_us: float = 0.0
    pres_mean_us: float = 0.0
    note: str = ""

    def holds(self, c: Criteria) -> bool:
        return (self.booted and self.drops <= c.max_drops and self.cycles > 0
                and self.skipped_fraction <= c.max_skipped_fraction)


@dataclass
class ScaleResult:
    """Everything measured for one N."""

    n: int
    cost: Run
    shortest_cycle_us: int | None = None
    probes: list[Run] = field(default_factory=list)


# -- one run ---------------------------------------------------------------------------------------
def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def _cpu_s(pid: int) -> tuple[float, float]:
    """User and system CPU seconds of the process and its children (psutil)."""
    import psutil

    try:
        root = psutil.Process(pid)
        procs = [root, *root.children(recursive=True)]
    except psutil.Error:
        return 0.0, 0.0
    user = system = 0.0
    for p in procs:
        try:
            t = p.cpu_times()
            user += t.user
            system += t.system
        except psutil.Error:
            pass
    return user, system


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


@dataclass
class _Sample:
    t: float
    mn: dict
    swarm: dict
    mn_cpu: tuple[float, float]
    swarm_cpu: tuple[float, float]


def _fresh_sample(mn_status: Path, swarm_status: Path, mn_pid: int, swarm_pid: int,
                  timeout: float = 3.0) -> _Sample | None:
    """A sample taken right after the MN rewrote its status file (so its counters and the CPU
    read now belong together); None if it was not rewritten within `timeout` s."""
    try:
        m0 = mn_status.stat().st_mtime_ns
    except OSError:
        m0 = 0
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            if mn_status.stat().st_mtime_ns != m0:
                cpu_mn, cpu_sw, t = _cpu_s(mn_pid), _cpu_s(swarm_pid), time.monotonic()
                mn = _read_json(mn_status)
                if mn:
                    return _Sample(t, mn, _read_json(swarm_status), cpu_mn, cpu_sw)
        except OSError:
            pass
        time.sleep(0.002)
    return None


def _all_operational(mn: dict, swarm: dict, n: int) -> bool:
    cns = mn.get("cns", {})
    return (mn.get("state") == "OPERATIONAL" and len(cns) == n
            and all(v.get("state") == "OPERATIONAL" for v in cns.values())
            and swarm.get("states", {}).get("OPERATIONAL") == n)


def _drops(mn: dict) -> int:
    return sum(v.get("lost", 0) for v in mn.get("cns", {}).values())


@contextmanager
def _processes(n: int, cycle_us: int, kind: str, rt: bool, folder: Path,
               pres_timeout_us: int | None = None) -> Iterator[tuple[Any, Any]]:
    """The MN and the swarm of nodes 1..N running (raw: in a fresh SwarmSegment)."""
    nodes = ",".join(str(i) for i in range(1, n + 1))
    common = ["--cycle-us", str(cycle_us), "--log-level", "warning", *(["--rt"] if rt else [])]
    mn_argv = [sys.executable, "-m", "epltools.bare_node", "mn", "--cns", nodes,
               "--status-file", str(folder / "mn.status.json"), *common,
               *(["--pres-timeout-us", str(pres_timeout_us)] if pres_timeout_us else [])]
    sw_argv = [sys.executable, "-m", "epltools.swarm", "--nodes", nodes,
               "--status-file", str(folder / "swarm.status.json"), *common]
    with open(folder / "mn.log", "ab") as mn_log, open(folder / "swarm.log", "ab") as sw_log:
        if kind == "raw":
            from epltools.swarm import SwarmSegment

            with SwarmSegment(swarm=range(1, n + 1), prefix="eplscale") as seg:
                sw = seg.popen(1, [*sw_argv, "--transport", "raw"], stdout=sw_log,
                               stderr=subprocess.STDOUT, env=_env())
                _wait_ready(sw, folder / "swarm.status.json")
                mn = seg.popen(240, [*mn_argv, "--transport", "raw", "--iface", "epl0"],
                               stdout=mn_log, stderr=subprocess.STDOUT, env=_env())
                yield mn, sw
            return
        base = f"127.{100 + os.getpid() % 100}.{os.getpid() // 100 % 250 + 1}.0"
        udp = ["--transport", "udp", "--udp-base", base]
        procs = [subprocess.Popen([*sw_argv, *udp], stdout=sw_log, stderr=subprocess.STDOUT,
                                  env=_env(), start_new_session=True)]
        try:
            _wait_ready(procs[0], folder / "swarm.status.json")
            procs.append(subprocess.Popen([*mn_argv, *udp], stdout=mn_log,
                                          stderr=subprocess.STDOUT, env=_env(),
                                          start_new_session=True))
            yield procs[1], procs[0]
        finally:
            for p in procs:
                _stop(p)


def _wait_ready(swarm: subprocess.Popen, status: Path, timeout: float = 60.0) -> None:
    """Until the swarm writes its status (its ports are open), so the MN's boot is not timed
    against the swarm's start-up; the MN then finds it whatever happens."""
    end = time.monotonic() + timeout
    while not status.exists() and swarm.poll() is None and time.monotonic() < end:
        time.sleep(0.05)


def _stop(p: subprocess.Popen) -> None:
    """SIGTERM to its process group, SIGKILL after 5 s; reaped."""
    import signal

    for sig, wait in ((signal.SIGTERM, 5), (signal.SIGKILL, 5)):
        if p.poll() is not None:
            return
        try:
            os.killpg(p.pid, sig)
        except (ProcessLookupError, PermissionError):
            return
        try:
            p.wait(wait)
            return
        except subprocess.TimeoutExpired:
            continue


def run_once(n: int, cycle_us: int, *, kind: str = "raw", rt: bool = False,
             window_s: float = 3.0, boot_timeout_s: float | None = None,
             stop_on_drop: bool = False, pres_timeout_us: int | None = None,
             folder: Path) -> Run:
    """Boot N CNs at `cycle_us`, then measure a window of `window_s` s (see the module doc);
    ``stop_on_drop``: give up as soon as a CN is dropped while booting (a search probe)."""
    folder.mkdir(parents=True, exist_ok=True)
    for f in ("mn.status.json", "swarm.status.json"):
        (folder / f).unlink(missing_ok=True)
    run = Run(n, cycle_us)
    if boot_timeout_s is None:
        boot_timeout_s = default_boot_timeout(n, cycle_us)
    mn_status, sw_status = folder / "mn.status.json", folder / "swarm.status.json"
    with _processes(n, cycle_us, kind, rt, folder, pres_timeout_us) as (mn, sw):
        end = time.monotonic() + boot_timeout_s
        while True:
            m, s = _read_json(mn_status), _read_json(sw_status)
            if _all_operational(m, s, n):
                break
            for p, what in ((mn, "MN"), (sw, "swarm")):
                if p.poll() is not None:
                    run.note = f"the {what} exited ({p.returncode}) while booting"
                    return run
            if stop_on_drop and _drops(m) > Criteria.max_drops:
                run.note = "a CN was dropped while booting"
                run.drops = _drops(m)
                return run
            if time.monotonic() >= end:
                run.note = f"not all {n} CNs OPERATIONAL within {boot_timeout_s:.0f} s"
                run.drops = _drops(m)
                return run
            time.sleep(0.05)
        run.booted = True
        run.boot_s = s.get("boot_s")
        if run.boot_s is not None:
            run.boot_cycles = round(run.boot_s * 1e6 / cycle_us, 1)
        time.sleep(0.3)  # the last NMT commands and their answers
        a = _fresh_sample(mn_status, sw_status, mn.pid, sw.pid)
        time.sleep(window_s)
        b = _fresh_sample(mn_status, sw_status, mn.pid, sw.pid)
        if a is None or b is None:
            run.note = "the MN's status file stopped being written"
            return run
        _measure(run, a, b)
    return run


def default_boot_timeout(n: int, cycle_us: int) -> float:
    """Generous: 20 s, plus 64 cycles per CN (the boot's IdentRequest, SDO and NMT steps
    share one asynchronous frame per cycle; twice the bare MN's configuration timeout)."""
    return 20.0 + 64 * n * cycle_us / 1e6


def _measure(run: Run, a: _Sample, b: _Sample) -> None:
    ca, cb = a.mn["counters"], b.mn["counters"]
    run.window_s = round(b.t - a.t, 3)
    run.cycles = cb["cycles"] - ca["cycles"]
    run.skipped = cb["cycles_skipped"] - ca["cycles_skipped"]
    slots = run.cycles + run.skipped
    run.skipped_fraction = run.skipped / slots if slots else 1.0
    run.drops = _drops(b.mn)
    cns_a, cns_b = a.mn["cns"], b.mn["cns"]
    run.missed_pres = sum(v["pres_missed"] - cns_a.get(k, {}).get("pres_missed", 0)
                          for k, v in cns_b.items())
    run.preq_stale = (b.swarm.get("totals", {}).get("preq_stale", 0)
                      - a.swarm.get("totals", {}).get("preq_stale", 0))
    dt = max(1e-9, b.t - a.t)
    mn_sys = b.mn_cpu[1] - a.mn_cpu[1]
    mn_cpu = mn_sys + b.mn_cpu[0] - a.mn_cpu[0]
    sw_cpu = sum(b.swarm_cpu) - sum(a.swarm_cpu)
    run.mn_cpu_percent = round(100 * mn_cpu / dt, 1)
    run.swarm_cpu_percent = round(100 * sw_cpu / dt, 1)
    if run.cycles:
        run.mn_us_per_cycle = round(mn_cpu * 1e6 / run.cycles, 2)
        run.mn_system_us_per_cycle = round(mn_sys * 1e6 / run.cycles, 2)
        run.mn_us_per_cn_cycle = round(run.mn_us_per_cycle / run.n, 2)
        run.swarm_us_per_cn_cycle = round(sw_cpu * 1e6 / run.cycles / run.n, 2)
    lat = [v["pres_latency_us"] for v in cns_b.values() if v.get("pres_received")]
    if lat:
        p50s = sorted(x["p50"] for x in lat)
        run.pres_p50_us = round(p50s[len(p50s) // 2], 1)
        run.pres_p99_us = round(max(x["p99"] for x in lat), 1)
        run.pres_mean_us = round(sum(x["mean"] for x in lat) / len(lat), 1)


# -- the search ------------------------------------------------------------------------------------
def _round_up(us: float, step: int = 50) -> int:
    return int(math.ceil(us / step) * step)


def shortest_cycle(n: int, *, kind: str, rt: bool, probe_s: float, resolution_us: int,
                   criteria: Criteria, folder: Path, echo=lambda s: None,
                   max_cycle_us: int = MAX_CYCLE_US, pres_timeout_us: int | None = None
                   ) -> tuple[int | None, list[Run]]:
    """The shortest cycle that holds for N CNs, and every probe made (see the module doc)."""
    probes: list[Run] = []

    def probe(cycle: int) -> bool:
        r = run_once(n, cycle, kind=kind, rt=rt, window_s=probe_s, stop_on_drop=True,
                     pres_timeout_us=pres_timeout_us, folder=folder / f"n{n}-c{cycle}")
        probes.append(r)
        ok = r.holds(criteria)
        echo(f"  N={n} {cycle} µs: {'holds' if ok else 'fails'} "
             f"({r.note or f'{r.skipped_fraction:.2%} skipped, {r.drops} drops'})")
        return ok

    fail, cycle = None, max(MIN_CYCLE_US, _round_up(n * START_US_PER_CN))
    while not probe(cycle):
        fail = cycle
        if cycle >= max_cycle_us:
            return None, probes
        cycle = min(max_cycle_us, _round_up(cycle * SEARCH_STEP))
    held = cycle
    lo = fail
    while lo is not None and held - lo > resolution_us:
        mid = _round_up((lo + held) / 2, min(50, resolution_us))
        if mid >= held or mid <= lo:
            break
        if probe(mid):
            held = mid
        else:
            lo = mid
    return held, probes


# -- growth ----------------------------------------------------------------------------------------
def fit_line(xs: list[float], ys: list[float]) -> dict[str, float] | None:
    """Least squares y = constant + slope·x, with r²; None with fewer than two distinct x."""
    pts = [(x, y) for x, y in zip(xs, ys) if y is not None]
    if len({x for x, _ in pts}) < 2:
        return None
    import numpy as np

    x = np.array([p[0] for p in pts], dtype=float)
    y = np.array([p[1] for p in pts], dtype=float)
    slope, const = np.polyfit(x, y, 1)
    pred = const + slope * x
    ss_tot = float(((y - y.mean()) ** 2).sum())
    r2 = 1.0 - float(((y - pred) ** 2).sum()) / ss_tot if ss_tot > 0 else 1.0
    return {"slope": round(float(slope), 3), "constant": round(float(const), 2),
            "r2": round(r2, 4)}


def bookkeeping_us(n: int, cycles: int = 200) -> dict[str, float]:
    """What the MN engine's per-cycle bookkeeping costs with N CNs, all OPERATIONAL, without
    any I/O (CPU µs of this thread, in this process, over an in-memory transport): the boot-up's
    step (once per cycle; it visits only the CNs still booting or whose state changed), the
    choice of the cycle's asynchronous service (once per cycle) and one status-file snapshot
    (the MN's status thread takes four a second, holding the GIL the cycle needs; it computes
    at most SUMMARIES_PER_SNAPSHOT PRes summaries) beside a complete one. The rest of the MN's
    µs per CN per cycle is its I/O: a PReq sent, a wait for the PRes, the PRes read."""
    from epl.dll.mn import CnSpec, ManagingNode
    from epl.nmt import NmtEvent
    from epl.runtime.status import MnStatus
    from epl.transport.memory import MemoryHub

    def cpu_us(fn, repeat: int) -> float:
        best = math.inf
        for _ in range(3):
            t0 = time.thread_time_ns()
            for _ in range(repeat):
                fn()
            best = min(best, (time.thread_time_ns() - t0) / repeat)
        return round(best / 1e3, 2)

    with MemoryHub() as hub:
        mn = ManagingNode(hub.attach(240), [CnSpec(i) for i in range(1, n + 1)])
        for ev in (NmtEvent.BOOT_TIMEOUT, NmtEvent.MANDATORY_CNS_IDENTIFIED,
                   NmtEvent.MANDATORY_CNS_READY, NmtEvent.START_OPERATION):
            mn.nmt.handle(ev)  # the MN OPERATIONAL, as in a running segment
        for view in mn.cns.values():
            mn.boot.assume_operational(view)
        for ring in mn.pres_latency_ns.values():
            for v in range(4096):
                ring.append(40_000 + v)
        status = MnStatus(mn)
        status.complete()  # every summary once, as the first live snapshots leave them
        out = {"boot_step_us": cpu_us(mn.boot.step, cycles),
               # the engine's own scheduler (a private method: what each SoA is made of)
               "schedule_us": cpu_us(mn._schedule, cycles),
               # the status file's snapshot (a bounded number of PRes summaries each time),
               # and the complete one of a run's end
               "status_snapshot_us": cpu_us(lambda: json.dumps(status.live()), 3),
               "status_snapshot_complete_us": cpu_us(lambda: json.dumps(status.complete()), 3)}
        mn.t.close()
    out["per_cycle_per_cn_us"] = round((out["boot_step_us"] + out["schedule_us"]) / n, 3)
    return out


def growth(results: list[ScaleResult]) -> dict[str, Any]:
    ns = [r.n for r in results]
    ok = [r for r in results if r.cost.booted and r.cost.cycles]
    return {
        "mn_us_per_cycle": fit_line([r.n for r in ok], [r.cost.mn_us_per_cycle for r in ok]),
        "swarm_us_per_cycle": fit_line([r.n for r in ok],
                                       [r.cost.swarm_us_per_cn_cycle * r.n for r in ok]),
        "shortest_cycle_us": fit_line(ns, [r.shortest_cycle_us for r in results]),
        "boot_s": fit_line([r.n for r in ok], [r.cost.boot_s for r in ok]),
    }


def plot(out: dict[str, Any], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = out["results"]
    ns = [r["n"] for r in rows]
    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    fig.suptitle(f"MN with N CNs ({out['transport']}{', --rt' if out['rt'] else ''})")

    def line(a, key, label, fmt):
        f = out["growth"].get(key)
        if f:
            xs = [0, max(ns)]
            a.plot(xs, [f["constant"] + f["slope"] * x for x in xs], fmt, lw=1,
                   label=f"fit {f['constant']:g} + {f['slope']:g}·N (r² {f['r2']:.3f})")

    a = ax[0][0]
    a.plot(ns, [r["cost"]["mn_us_per_cycle"] for r in rows], "o", label="MN")
    a.plot(ns, [r["cost"]["swarm_us_per_cn_cycle"] * r["n"] for r in rows], "s",
           label="swarm (all N CNs)")
    line(a, "mn_us_per_cycle", "MN", "C0--")
    line(a, "swarm_us_per_cycle", "swarm", "C1--")
    a.set(title="CPU per cycle", xlabel="N CNs", ylabel="µs")
    a.legend(fontsize=8)
    a = ax[0][1]
    a.plot(ns, [r["cost"]["pres_p50_us"] for r in rows], "o-", label="p50 (median CN)")
    a.plot(ns, [r["cost"]["pres_p99_us"] for r in rows], "s-", label="p99 (worst CN)")
    a.set(title="PReq → PRes at the MN", xlabel="N CNs", ylabel="µs")
    a.legend(fontsize=8)
    a = ax[1][0]
    held = [(r["n"], r["shortest_cycle_us"]) for r in rows if r["shortest_cycle_us"]]
    if held:
        a.plot(*zip(*held), "o", label="shortest cycle held")
    a.plot(ns, [n * START_US_PER_CN for n in ns], ":", color="grey",
           label=f"N × {START_US_PER_CN} µs (search start)")
    line(a, "shortest_cycle_us", "", "C0--")
    a.set(title="Shortest cycle without drops (≤ 1 % skipped)", xlabel="N CNs", ylabel="µs")
    a.legend(fontsize=8)
    a = ax[1][1]
    a.plot(ns, [r["cost"]["boot_s"] for r in rows], "o", label="boot (cost run's cycle)")
    line(a, "boot_s", "", "C0--")
    a.set(title="Boot: first IdentRequest → all OPERATIONAL", xlabel="N CNs", ylabel="s")
    a.legend(fontsize=8)
    for row in ax:
        for a in row:
            a.grid(alpha=0.3)
            a.set_xlim(left=0)
            a.set_ylim(bottom=0)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# -- the command -----------------------------------------------------------------------------------
def _counts(ctx: click.Context, param: click.Parameter, text: str) -> tuple[int, ...]:
    try:
        ns = tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise click.BadParameter(f"{text!r}: give CN counts like 3,10,30,100") from None
    if not ns or any(not 1 <= n <= 239 for n in ns):
        raise click.BadParameter(f"{text!r}: each count is 1..239 (POWERLINK's CNs)")
    return tuple(sorted(set(ns)))


def _plot_path(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    if value is not None:
        parent = Path(value).resolve().parent
        if not parent.is_dir():
            raise click.BadParameter(f"{value!r}: folder {str(parent)!r} does not exist")
        if not value.lower().endswith((".png", ".svg", ".pdf")):
            raise click.BadParameter(f"{value!r}: a .png, .svg or .pdf file")
    return value


@click.command("scale")
@click.option("--cns", "counts", default="3,10,30,100", show_default=True, callback=_counts,
              help="the numbers of CNs to run (nodes 1..N), each 1..239")
@click.option("--cycle-us", type=click.IntRange(MIN_CYCLE_US, MAX_CYCLE_US), default=None,
              help=f"the cost runs' cycle [default: {COST_US_PER_CN} µs per CN, ≥ 1000]")
@click.option("--measure-s", type=click.FloatRange(0.5, 3600), default=10.0, show_default=True,
              help="the cost run's measured window")
@click.option("--search/--no-search", default=True, show_default=True,
              help="search the shortest cycle held for each N")
@click.option("--probe-s", type=click.FloatRange(0.5, 600), default=3.0, show_default=True,
              help="each search probe's measured window")
@click.option("--resolution-us", type=click.IntRange(10, 10_000), default=50,
              show_default=True, help="the search stops when it is this close")
@click.option("--transport", "kind", type=click.Choice(["raw", "udp"]), default="raw",
              show_default=True)
@click.option("--rt", is_flag=True, help="the MN and the swarm with --rt")
@click.option("--pres-timeout-us", type=click.IntRange(50, 100_000), default=None,
              help="the MN's PRes timeout for every CN (default: its 0x1F92, 400 µs)")
@click.option("--json", "as_json", is_flag=True)
@click.option("--plot", "plot_path", default=None, callback=_plot_path,
              help="draw the growth into this .png/.svg/.pdf")
@click.option("--keep", type=click.Path(file_okay=False), default=None,
              help="keep the runs' logs and status files here")
def command(counts: tuple[int, ...], cycle_us: int | None, measure_s: float, search: bool,
            probe_s: float, resolution_us: int, kind: str, rt: bool,
            pres_timeout_us: int | None, as_json: bool, plot_path: str | None,
            keep: str | None) -> None:
    """The MN with 3, 10, 30, 100 ... CNs: cost per CN per cycle, shortest cycle, boot time."""
    if kind == "raw":
        from epltools.netns import netns_unavailable_reason

        why = netns_unavailable_reason()
        if why:
            raise click.ClickException(f"the raw scale benchmark runs in namespaces: {why} "
                                       "(--transport udp runs without)")
    criteria = Criteria()
    def echo(line: str) -> None:  # progress on stderr: stdout is the result only
        click.echo(line, err=True)

    with (_kept(keep) if keep else tempfile.TemporaryDirectory(prefix="eplcell-scale-")) as d:
        folder = Path(d)
        results: list[ScaleResult] = []
        for n in counts:
            cyc = cycle_us or max(1000, _round_up(n * COST_US_PER_CN, 500))
            echo(f"N={n}: cost at {cyc} µs, {measure_s:g} s")
            cost = run_once(n, cyc, kind=kind, rt=rt, window_s=measure_s,
                            pres_timeout_us=pres_timeout_us, folder=folder / f"n{n}-cost")
            if cost.note:
                echo(f"  {cost.note}")
            res = ScaleResult(n, cost)
            if search:
                res.shortest_cycle_us, res.probes = shortest_cycle(
                    n, kind=kind, rt=rt, probe_s=probe_s, resolution_us=resolution_us,
                    criteria=criteria, folder=folder, echo=echo,
                    pres_timeout_us=pres_timeout_us)
                held = res.shortest_cycle_us
                if not cost.booted and held and held > cyc:
                    # the N did not boot at the default cycle: its cost where it holds
                    echo(f"N={n}: cost again at {held} µs, the shortest cycle held")
                    again = run_once(n, held, kind=kind, rt=rt, window_s=measure_s,
                                     pres_timeout_us=pres_timeout_us,
                                     folder=folder / f"n{n}-cost-held")
                    if again.booted:
                        again.note = f"at {cyc} µs: {cost.note}; measured at the shortest held"
                        res.cost = again
            results.append(res)
        out = {"transport": kind, "rt": rt, "machine": f"{os.cpu_count()} CPUs",
               "pres_timeout_us": pres_timeout_us,
               "criteria": asdict(criteria), "measure_s": measure_s, "probe_s": probe_s,
               "results": [asdict(r) for r in results], "growth": growth(results),
               "bookkeeping_us": {n: bookkeeping_us(n) for n in counts}}
        if keep:
            out["run_dir"] = str(folder)
    if plot_path:
        plot(out, plot_path)
    if as_json:
        click.echo(json.dumps(out, indent=1))
        return
    _print(out)


@contextmanager
def _kept(path: str) -> Iterator[str]:
    Path(path).mkdir(parents=True, exist_ok=True)
    yield path


def _print(out: dict[str, Any]) -> None:
    click.echo(f"MN with N CNs, {out['transport']}{' --rt' if out['rt'] else ''}; "
               f"holds = 0 drops and ≤ {out['criteria']['max_skipped_fraction']:.0%} skipped")
    click.echo(f"{'N':>4} {'cycle':>6} {'boot s':>7} {'skip %':>6} {'drops':>5} "
               f"{'MN µs/cyc':>9} {'of it sys':>9} {'µs/CN/cyc':>9} {'swarm µs/CN':>11} "
               f"{'PRes p50':>8} {'p99':>7} {'MN %':>5} {'swarm %':>7} {'shortest':>8}")
    for r in out["results"]:
        c = r["cost"]
        boot = f"{c['boot_s']:.2f}" if c["boot_s"] is not None else "-"
        short = r["shortest_cycle_us"] if r["shortest_cycle_us"] else "-"
        click.echo(f"{r['n']:>4} {c['cycle_us']:>6} {boot:>7} {100 * c['skipped_fraction']:>6.2f} "
                   f"{c['drops']:>5} {c['mn_us_per_cycle']:>9.1f} "
                   f"{c['mn_system_us_per_cycle']:>9.1f} {c['mn_us_per_cn_cycle']:>9.2f} "
                   f"{c['swarm_us_per_cn_cycle']:>11.2f} {c['pres_p50_us']:>8.1f} "
                   f"{c['pres_p99_us']:>7.1f} {c['mn_cpu_percent']:>5.1f} "
                   f"{c['swarm_cpu_percent']:>7.1f} {short:>8}")
        if c["note"]:
            click.echo(f"     ({c['note']})")
    g = out["growth"]
    for key, what, unit in (("mn_us_per_cycle", "MN CPU per cycle", "µs"),
                            ("shortest_cycle_us", "shortest cycle", "µs"),
                            ("boot_s", "boot time", "s")):
        f = g.get(key)
        if f:
            click.echo(f"{what}: {f['constant']:g} {unit} + {f['slope']:g} {unit} per CN "
                       f"(r² {f['r2']:.3f})")
    click.echo("MN bookkeeping without I/O, CPU µs (boot step + schedule per cycle; "
               "status snapshot, 4 a second):")
    for n, b in out["bookkeeping_us"].items():
        click.echo(f"  N={n}: {b['boot_step_us']:g} + {b['schedule_us']:g} per cycle "
                   f"({b['per_cycle_per_cn_us']:g} per CN); snapshot {b['status_snapshot_us']:g}, "
                   f"complete {b['status_snapshot_complete_us']:g}")
