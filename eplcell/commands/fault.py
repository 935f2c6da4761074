"""`eplcell fault`: inject a fault into a running cell, undo it, list it, soak the cell.

Every fault is logged to ``faults.log`` in the run folder (see :mod:`eplcell.faults`). With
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

from eplcell import faults as F
from eplcell.commands.output_file import OutputFile


def _run(run_dir: str | None) -> F.RunCell:
    from eplcell.run_folder import latest

    path = Path(run_dir) if run_dir else latest().path
    if not path.exists():
        raise click.UsageError(f"no cell at {path}: start one with `eplcell up` or give "
                               "--run-dir")
    from eplcell import sandbox

    sandbox.join(path)  # a plain user's cell: act from inside its user namespace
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


def _process_fault(kind: str, help_text: str) -> None:
    """`eplcell fault stop|kill NODE [--for S]`: a fault on the appliance's process."""

    @command.command(kind, help=help_text)
    @click.argument("node")
    @_for
    @_run_dir
    def cmd(node, for_s, run_dir) -> None:
        _apply(_run(run_dir), F.FaultSpec(kind, node), for_s)


_process_fault("stop", "SIGSTOP NODE's appliance (a hung device); SIGCONT at the end.")
_process_fault("kill", "SIGKILL NODE's appliance; started again from its argv at the end.")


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
    from eplcell.faults.analysis import episode_figures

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
@click.option("--out", type=OutputFile(), default=None,
              help="write samples and summary as JSON here")
@_run_dir
def soak_cmd(duration, start_cell, transport, cycle_us, out, run_dir) -> None:
    """Sample RSS/CPU of every appliance and the MN's counters once a second; summarise."""
    from eplcell.faults.soak import soak

    if start_cell:
        from eplcell.cell import Cell

        from eplcell.run_folder import RUNS_ROOT

        rd = run_dir or str(RUNS_ROOT / time.strftime("soak-%Y%m%d-%H%M%S"))
        with Cell(rd, transport, cycle_us) as cell:
            time.sleep(3)  # boot
            result = soak(F.RunCell.load(cell.run_dir), duration)
    else:
        result = soak(_run(run_dir), duration)
    if out:
        Path(out).write_text(json.dumps(result, indent=1))
    click.echo(result["text"])
    sys.stdout.flush()


@command.command("campaign")
@click.option("--cycle-us", type=click.IntRange(200, 100_000), default=1000, show_default=True)
@click.option("--pres-timeout-us", type=click.IntRange(50, 100_000), default=None)
@click.option("--run-dir", type=click.Path(file_okay=False), default=None)
@click.option("--out", type=OutputFile(), default=None, help="figures as JSON")
def campaign_cmd(cycle_us, pres_timeout_us, run_dir, out) -> None:
    """Start a raw cell with a capture, inject the standard faults one by one, print a table
    of what the cell did (markdown)."""
    from eplcell.cell import can_use_netns
    from eplcell.faults.campaign import run_campaign

    why = can_use_netns()
    if why:
        raise click.UsageError(f"campaign needs a --transport raw cell: {why}")
    from eplcell.run_folder import RUNS_ROOT

    rd = Path(run_dir) if run_dir else RUNS_ROOT / time.strftime("campaign-%Y%m%d-%H%M%S")
    result = run_campaign(rd, cycle_us, pres_timeout_us, say=lambda s: click.echo(s, err=True))
    if out:
        Path(out).write_text(json.dumps(result.rows, indent=1))
    click.echo(result.table)
