"""`eplcell up`: start the cell, show a live status line, stop it cleanly."""
from __future__ import annotations

import contextlib
import os
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import click

from epltools.netns import NetnsError
from eplcell import sandbox
from eplcell.cell import Cell, can_use_netns
from eplcell.commands.output_file import OutputFile
from eplcell.outputs import write_outputs
from eplcell.preflight import CellStartError
from eplcell.run_folder import RunFolder, RunFolderError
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


#: the cell's cycle (docs/DESIGN.md, "Timing"): 1 ms, as the paper's cell runs
SPEC_CYCLE_US = 1000
#: the whole cell (plant and vision PC with the four nodes) gets 1 ms from this many cores:
#: with real-time priorities from two, without them from four
WHOLE_CELL_1MS_CORES_RT = 2
WHOLE_CELL_1MS_CORES = 4


def default_cycle_us(names: tuple[str, ...], cores: int | None = None, rt: bool = True) -> int:
    """1 ms, except for the whole cell without real-time priorities on fewer than 4 cores (or
    with them on one core), which gets 2 ms.

    Measured on the 2-core machine (docs/BENCHMARKS.md, "khugepaged"): with real time the six
    appliances hold 1 ms, 19 of 20 30-s runs without a CN drop (the one at the boot) and
    0.02-0.17 % of the cycles skipped, at ~150 % of the 200 %. Without real time (a plain
    user, or --no-rt) the nodes share the cores with the plant and the vision PC at equal
    rights and 1 ms does not hold (docs/BENCHMARKS.md, "Without root at 1 ms": 3.5-22 %
    skipped, a few drops a run); 2 ms does. What costs is the vision PC's pipeline and Modbus
    exchange, in bursts at each frame ("What of the vision PC it is": the frames over zenoh
    alone cost little, a Modbus server off the MN's GIL gained nothing). Without the vision PC
    1 ms skips 0.7-3.9 %, and the POWERLINK nodes alone (`--appliances powerlink`) keep 1 ms.
    """
    cores = cores if cores is not None else (os.cpu_count() or 1)
    whole = "plant" in names and "vision_pc" in names
    enough = WHOLE_CELL_1MS_CORES_RT if rt else WHOLE_CELL_1MS_CORES
    return 2 * SPEC_CYCLE_US if whole and cores < enough else SPEC_CYCLE_US


@contextlib.contextmanager
def start_cell(cell: Cell) -> Iterator[Cell]:
    """``with start_cell(Cell(...)) as cell:``; a cell that cannot start is one line that
    says what to do (a taken port, no permission), not a traceback."""
    try:
        cell.start()
    except (CellStartError, RunFolderError, OSError, NetnsError) as exc:
        cell.stop()
        raise click.ClickException(f"the cell cannot start: {start_error(exc)}") from None
    except BaseException:
        cell.stop()
        raise
    try:
        yield cell
    finally:
        cell.stop()


def start_error(exc: BaseException) -> str:
    if isinstance(exc, PermissionError):
        where = f" ({exc.filename})" if exc.filename else ""
        return (f"{exc.strerror}{where}: give --run-dir a folder you can write, or run as root "
                "for namespaces and real time")
    if isinstance(exc, OSError) and exc.strerror:
        return f"{exc.strerror}" + (f": {exc.filename}" if exc.filename else "")
    return str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__


def _inner_argv(run_dir: str) -> list[str]:
    """This command line again for the sandboxed inner process, with the run folder fixed."""
    args = sys.argv[1:]
    i = args.index("up") if "up" in args else -1
    rest = args[i + 1:]
    if "--run-dir" not in rest and not any(a.startswith("--run-dir=") for a in rest):
        rest = [*rest, "--run-dir", run_dir]
    return ["up", *rest]


def _begin_run(run_dir: str) -> None:
    """Make ``run_dir`` and clear what an earlier run left there (eplcell.run_folder)."""
    try:
        Path(run_dir).mkdir(parents=True, exist_ok=True)
        RunFolder(run_dir).begin()
    except (OSError, RunFolderError) as exc:
        raise click.ClickException(f"the cell cannot start: {start_error(exc)}") from None


def _default_run_dir() -> str:
    return os.path.join(os.environ.get("TMPDIR", "/tmp"), "eplcell",
                        time.strftime("run-%Y%m%d-%H%M%S"))


@click.command()
@click.option("--transport", type=click.Choice(["auto", "raw", "udp"]), default="auto",
              show_default=True, help="raw: namespaces and veth (root); udp: loopback")
@click.option("--duration", type=click.FloatRange(min=0.5), default=None,
              help="seconds to run (default: until Ctrl-C)")
@click.option("--cycle-us", type=click.IntRange(200, 100_000), default=None,
              help="POWERLINK cycle (0x1006) [default: 1000; the whole cell without real time "
                   "on < 4 cores: 2000]")
@click.option("--capture", type=OutputFile(), default=None,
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
@click.option("--report", "report_path", type=OutputFile(), default=None,
              help="write the self-score as JSON here (and a picture beside it, .png)")
@click.option("--cdc", type=click.Path(dir_okay=False, exists=True), default=None,
              help="boot the panel from this CDC (`eplcell cdc`): CNs, cycle, each CN's DCF")
@click.option("--cns", "foreign_cns", default="",
              help="foreign CNs on the segment: N, N=any (no identity check), "
                   "N=VENDOR:PRODUCT; each gets a host (namespace) of its own, see docs/interop.md")
@click.option("--tracker", type=click.Choice(["fresh", "paper"]), default=None,
              help="the camera CN's tracker at power-up (Tracker_Mode_U8) [default: fresh]")
@click.option("--motion", type=click.Choice(["cyclic", "profile"]), default=None,
              help="how the drive follows the targets (the panel's 0x2000/12): cyclic synchronous "
                   "position from the panel's set-point generator, or a profile position target "
                   "per sample [default: cyclic]")
@click.option("--events-from", "events_from", type=click.Path(exists=True, dir_okay=False),
              default=None, help="the camera CN's events come from this recording (AEDAT 4 / "
                                 "3.1 / 2.0, .npz ...), replayed by the plant in real time")
def command(transport: str, duration: float | None, cycle_us: int | None, capture: str | None,
            run_dir: str | None, rt: bool | None, quiet: bool, appliances: str, source: str | None,
            path_: int | None, speed: str | None, seed: int | None,
            report_path: str | None, cdc: str | None, foreign_cns: str, tracker: str | None,
            motion: str | None, events_from: str | None) -> None:
    """Start the cell: each appliance its own process, POWERLINK between MN 240 and CNs 1-3."""
    names = parse_appliances(appliances)
    if sandbox.inside():
        sandbox.prepare()
    why_not = can_use_netns()
    if why_not is not None and transport in ("auto", "raw") and not sandbox.inside():
        # no root: the same namespaces and raw frames in a user namespace of the user's own
        no_sandbox = sandbox.unavailable_reason()
        if no_sandbox is None:
            run_dir = run_dir or _default_run_dir()
            _begin_run(run_dir)
            click.echo(f"eplcell: {why_not}: the cell runs in a user namespace of your own "
                       "(raw Ethernet in namespaces, no real-time priorities)", err=True)
            sys.exit(sandbox.run(_inner_argv(run_dir), run_dir, 8080))
        why_not = f"{why_not}, and {no_sandbox}"
    if transport == "auto":
        transport = "raw" if why_not is None else "udp"
        if why_not is not None:
            click.echo(f"eplcell: {why_not}: using POWERLINK/UDP on loopback", err=True)
    elif transport == "raw" and why_not is not None:
        raise click.UsageError(f"--transport raw: {why_not}")
    if cycle_us is None and cdc:
        # the CDC's NMT_CycleLen_U32 for every node (the MN takes it from there anyway)
        from epl.cdc import Cdc, CdcError

        try:
            with open(cdc, "rb") as f:
                raw = Cdc.parse(f.read()).value(0x1006, 0)
        except (CdcError, OSError) as exc:
            raise click.BadParameter(str(exc), param_hint="--cdc") from None
        cycle_us = int.from_bytes(raw, "little") if raw else None
    if rt is None:
        # real time where it can be had: as root on raw Ethernet (in a user namespace it is
        # refused; docs/BENCHMARKS.md, whole cell, has the figures with and without)
        rt = transport == "raw" and not sandbox.inside()
    if cycle_us is None:
        cycle_us = default_cycle_us(names, rt=rt)
        if cycle_us != SPEC_CYCLE_US:
            click.echo(f"eplcell: the whole cell on {os.cpu_count()} cores"
                       f"{'' if rt else ' without real-time priorities'}: {cycle_us} µs cycle "
                       f"(--cycle-us {SPEC_CYCLE_US} for 1 ms; docs/BENCHMARKS.md, whole cell)",
                       err=True)
    from eplcell.commands.cdc import parse_cns

    parse_cns(foreign_cns)  # a bad item: one line, exit 2
    if foreign_cns:
        # a foreign device in place of a cell CN: that appliance is not started
        replaced = {int(t.partition("=")[0]) for t in foreign_cns.split(",") if t.strip()}
        names = tuple(n for n in names if APPLIANCES[n] not in replaced)
    if events_from:
        if "plant" not in names:
            raise click.UsageError("--events-from: the plant replays the recording; it is not "
                                   "in --appliances")
        from appliances.common.recordings import RecordingError, open_events

        try:  # its header now, not after the cell has started (the plant reads it all)
            open_events(events_from)
        except RecordingError as exc:
            raise click.BadParameter(str(exc), param_hint="--events-from") from None
        events_from = str(Path(events_from).resolve())
        click.echo("eplcell: events from the recording (the tracking error is scored against "
                   "the simulated ball, not the recorded object)", err=True)
    opts = CellOptions(cycle_us=cycle_us, rt=rt, seed=seed, source=source, path=path_,
                       speed=speed, cdc=os.path.abspath(cdc) if cdc else None,
                       foreign_cns=foreign_cns, events_from=events_from, tracker=tracker,
                       motion=motion)
    if capture and transport != "raw":
        raise click.UsageError("--capture records the raw segment (root); over UDP use "
                               "tshark -i lo -f 'udp port 3819' -w FILE.pcap")
    run_dir = run_dir or _default_run_dir()
    # the HMI's operator token, made here so it can be printed before the panel runs
    from appliances.mn_panel.hmi.server import load_or_create_token

    if not sandbox.inside():
        _begin_run(run_dir)
    try:
        hmi_token = load_or_create_token(Path(run_dir, "hmi.token"))
    except OSError as exc:
        raise click.ClickException(f"the cell cannot start: {start_error(exc)}") from None
    stop = {"flag": False}

    def _sig(*_: object) -> None:
        stop["flag"] = True

    old = signal.signal(signal.SIGTERM, _sig)
    try:
        with start_cell(Cell(run_dir, transport, cycle_us, rt=rt, capture=capture,
                             appliances=names, options=opts)) as cell:
            click.echo(f"eplcell: run folder {run_dir} ({transport})", err=True)
            if cell.removed_stale:
                click.echo(f"eplcell: removed {len(cell.removed_stale)} network namespaces "
                           "a killed run left behind (and what still ran in them)", err=True)
            hmi_url = cell.hmi.url if cell.hmi is not None else \
                os.environ.get(sandbox.HMI_URL_ENV) if "mn_panel" in names else None
            if hmi_url:
                pan = cell.settings["mn_panel"]
                click.echo(f"eplcell: HMI {hmi_url}#token={hmi_token}  (operator token "
                           f"also in {cell.folder.hmi_token})", err=True)
                if pan.netns and not sandbox.inside():
                    click.echo(f"eplcell: on the segment the HMI is "
                               f"http://{pan.ipv4}:{opts.hmi_port}/", err=True)
            for n in opts.foreign_nodes():  # where the user's own device goes
                if cell.segment is not None:
                    h = cell.segment.host(n)
                    click.echo(f"eplcell: foreign CN {n}: namespace {h.netns}, interface "
                               f"epl0 (e.g. ip netns exec {h.netns} unshare -m sh -c 'mount -t "
                               "tmpfs tmpfs /dev/shm && demo_cn_console -n "
                               f"{n} -d epl0', see docs/interop.md)", err=True)
                else:
                    click.echo(f"eplcell: foreign CN {n}: POWERLINK/UDP at 127.0.1.{n}:3819",
                               err=True)
            live = None
            if not quiet:
                tty = sys.stderr.isatty()
                live = (lambda ln: click.echo("\r\033[K" + ln[:200], nl=False, err=True)) if tty \
                    else (lambda ln: click.echo(ln, err=True))
            dead = cell.watch(duration, lambda: stop["flag"], live)
            for p in dead:
                click.echo(f"\neplcell: {p.name} exited with code {p.popen.returncode}; last "
                           f"log lines:\n{p.log_tail()}", err=True)
            if dead:
                sys.exit(1)
        for line in write_outputs(cell, source=source, capture=capture,
                                  report_path=report_path):
            click.echo(line)
    finally:
        signal.signal(signal.SIGTERM, old)
