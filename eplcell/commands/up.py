"""`eplcell up`: start the cell, show a live status line, stop it cleanly."""
from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

import click

from eplcell.cell import Cell, can_use_netns
from eplcell.topology import APPLIANCES, POWERLINK, START_ORDER, CellOptions

#: the default set of appliances (`--appliances`)
DEFAULT_APPLIANCES = "all"


def parse_appliances(text: str) -> tuple[str, ...]:
    """`all`, `powerlink`, or a comma list of appliance names."""
    if text == "all":
        return START_ORDER
    if text == "powerlink":
        return POWERLINK
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in APPLIANCES]
    if bad or not names:
        raise click.BadParameter(f"unknown appliance {', '.join(bad) or text!r}; known: "
                                 + ", ".join(START_ORDER) + ", or all / powerlink")
    return names


#: the cell's design cycle (CELL.md §3)
SPEC_CYCLE_US = 1000


def default_cycle_us(names: tuple[str, ...], cores: int | None = None) -> int:
    """1 ms, except for the whole cell (plant and vision PC too) on fewer than 4 cores.

    Measured on the 2-core machine (docs/BENCHMARKS.md): with all six appliances at 1 ms, the
    Python nodes, the plant and the vision PC want ~190 % of the two cores; the MN skips ~10 %
    of its cycles and drops each CN a few times a minute, even under SCHED_FIFO, and the vision
    PC starves. At 2 ms: no drop, ~0.7 % skipped, and the tracking error is a third.
    """
    cores = cores if cores is not None else (os.cpu_count() or 1)
    whole = "plant" in names and "vision_pc" in names
    return 2 * SPEC_CYCLE_US if whole and cores < 4 else SPEC_CYCLE_US


def _default_run_dir() -> str:
    return os.path.join(os.environ.get("TMPDIR", "/tmp"), "eplcell",
                        time.strftime("run-%Y%m%d-%H%M%S"))


@click.command()
@click.option("--transport", type=click.Choice(["auto", "raw", "udp"]), default="auto",
              show_default=True, help="raw: namespaces and veth (root); udp: loopback")
@click.option("--duration", type=click.FloatRange(min=0.5), default=None,
              help="seconds to run (default: until Ctrl-C)")
@click.option("--cycle-us", type=click.IntRange(200, 100_000), default=None,
              help="POWERLINK cycle (0x1006); default 1000, or 2000 for the whole cell on "
                   "fewer than 4 cores")
@click.option("--capture", type=click.Path(dir_okay=False), default=None,
              help="write every frame of the segment to this pcap")
@click.option("--run-dir", type=click.Path(file_okay=False), default=None)
@click.option("--rt/--no-rt", default=None,
              help="SCHED_FIFO, mlockall, cpu_dma_latency in each node and the plant "
                   "(default: on with --transport raw, i.e. as root)")
@click.option("--quiet", is_flag=True, help="no live status line")
@click.option("--appliances", default=DEFAULT_APPLIANCES, show_default=True,
              help="all, powerlink (MN + 3 CNs), or a comma list of appliance names")
@click.option("--source", type=click.Choice(["event", "frame", "manual", "home"]), default=None)
@click.option("--path", "path_", type=click.IntRange(1, 3), default=None)
@click.option("--speed", type=click.Choice(["low", "medium", "high"]), default=None)
@click.option("--seed", type=int, default=None)
@click.option("--report", "report_path", type=click.Path(dir_okay=False), default=None,
              help="write the self-score as JSON here (and a picture beside it, .png)")
@click.option("--tracker", type=click.Choice(["fresh", "paper"]), default=None,
              help="the camera CN's tracker at power-up (Tracker_Mode_U8) [default: paper]")
@click.option("--events-from", "events_from", type=click.Path(exists=True, dir_okay=False),
              default=None, help="the camera CN's events come from this recording (AEDAT 4 / "
                                 "3.1 / 2.0, .npz ...), replayed by the plant in real time")
def command(transport: str, duration: float | None, cycle_us: int | None, capture: str | None,
            run_dir: str | None, rt: bool | None, quiet: bool, appliances: str, source: str | None,
            path_: int | None, speed: str | None, seed: int | None,
            report_path: str | None, tracker: str | None, events_from: str | None) -> None:
    """Start the cell: each appliance its own process, POWERLINK between MN 240 and CNs 1-3."""
    names = parse_appliances(appliances)
    why_not = can_use_netns()
    if transport == "auto":
        transport = "raw" if why_not is None else "udp"
        if why_not is not None:
            click.echo(f"eplcell: {why_not}: using POWERLINK/UDP on loopback", err=True)
    elif transport == "raw" and why_not is not None:
        raise click.UsageError(f"--transport raw: {why_not}")
    if cycle_us is None:
        cycle_us = default_cycle_us(names)
        if cycle_us != SPEC_CYCLE_US:
            click.echo(f"eplcell: {len(names)} appliances on {os.cpu_count()} cores: "
                       f"{cycle_us} µs cycle (--cycle-us {SPEC_CYCLE_US} for 1 ms; see "
                       "docs/BENCHMARKS.md, whole cell)", err=True)
    if rt is None:
        # six processes on two cores: without SCHED_FIFO the MN skipped 31 % of its 1 ms
        # cycles and dropped each CN ~1/s; with it, 0 drops (docs/BENCHMARKS.md, whole cell)
        rt = transport == "raw"
    if events_from:
        if "plant" not in names:
            raise click.UsageError("--events-from: the plant replays the recording; it is not "
                                   "in --appliances")
        events_from = str(Path(events_from).resolve())
        click.echo("eplcell: events from the recording (the tracking error is scored against "
                   "the simulated ball, not the recorded object)", err=True)
    opts = CellOptions(cycle_us=cycle_us, rt=rt, seed=seed, source=source, path=path_,
                       speed=speed, events_from=events_from, tracker=tracker)
    if capture and transport != "raw":
        raise click.UsageError("--capture records the raw segment (root); over UDP use "
                               "tshark -i lo -f 'udp port 3819' -w FILE.pcap")
    run_dir = run_dir or _default_run_dir()
    # HMI (issue 9): the operator token, made here so it can be printed before the panel runs
    from appliances.mn_panel.hmi.server import load_or_create_token

    Path(run_dir).mkdir(parents=True, exist_ok=True)
    hmi_token = load_or_create_token(Path(run_dir, "hmi.token"))
    stop = {"flag": False}

    def _sig(*_: object) -> None:
        stop["flag"] = True

    old = signal.signal(signal.SIGTERM, _sig)
    try:
        with Cell(run_dir, transport, cycle_us, rt=rt, capture=capture, appliances=names,
                  options=opts) as cell:
            click.echo(f"eplcell: run folder {run_dir} ({transport})", err=True)
            if "mn_panel" in cell.settings:  # HMI (issue 9)
                pan = cell.settings["mn_panel"]
                url = f"http://{pan.ipv4}:{opts.hmi_port}/"
                click.echo(f"eplcell: HMI {url}#token={hmi_token}  (operator token also in "
                           f"{Path(run_dir, 'hmi.token')})", err=True)
                if pan.netns:
                    click.echo(f"eplcell: the HMI listens in namespace {pan.netns}: e.g. "
                               f"ip netns exec {pan.netns} chromium --no-sandbox {url}, or "
                               "forward it, see docs/hmi.md", err=True)
            end = time.monotonic() + duration if duration else None
            last_line = 0.0
            try:
                while not stop["flag"] and (end is None or time.monotonic() < end):
                    dead = cell.failed()
                    if dead:
                        for p in dead:
                            click.echo(f"\neplcell: {p.name} exited with code "
                                       f"{p.popen.returncode}; last log lines:\n"
                                       f"{p.log_tail()}", err=True)
                        sys.exit(1)
                    if not quiet and time.monotonic() - last_line > 0.5:
                        last_line = time.monotonic()
                        line = cell.status_line()
                        if sys.stderr.isatty():
                            click.echo("\r\033[K" + line[:200], nl=False, err=True)
                        else:
                            click.echo(line, err=True)
                    time.sleep(0.1)
            except KeyboardInterrupt:
                pass
        summary = cell.statuses()  # the nodes wrote their final status as they stopped
        if "plant" in names:
            from eplcell import report as rep

            report, arrays = rep.build(Path(run_dir), source=source or "event",
                                       cpu_percent=cell.final_cpu,
                                       capture=Path(capture) if capture else None)
            out = Path(report_path) if report_path else Path(run_dir, "report.json")
            out.write_text(json.dumps(report, indent=2))
            rep.picture(out.with_suffix(".png"), report, arrays)
            click.echo(rep.table(report))
            click.echo(f"report: {out} (+ {out.with_suffix('.png').name})")
        Path(run_dir, "summary.json").write_text(json.dumps(summary, indent=2))
        click.echo("", err=True)
        for name, st in summary.items():
            state = (st or {}).get("state") or ("running" if st else "no status")
            click.echo(f"{name:10s} {state}")
        if capture:
            click.echo(f"capture: {capture}")
    finally:
        signal.signal(signal.SIGTERM, old)
