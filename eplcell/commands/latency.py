"""`eplcell latency FILE` / `eplcell latency --live`: the per-cycle analysis users otherwise do in
Wireshark, of a capture file or of a segment as it runs."""
from __future__ import annotations

import json
import signal
import sys

import click

from eplcell.commands.output_file import OutputFile


@click.command()
@click.argument("file", type=click.Path(dir_okay=False), required=False)
@click.option("--json", "as_json", is_flag=True,
              help="Print the report as one JSON object (--live: one JSON line a window).")
@click.option("--plot", "plot_path", type=OutputFile(),
              help="Write jitter and response-time histograms to this PNG.")
@click.option("--cycle-us", type=click.FloatRange(min=0, min_open=True),
              help="Configured cycle time (0x1006) in µs; default: the cell's, or the median "
                   "SoC period.")
@click.option("--live", is_flag=True,
              help="Watch a running segment instead of a file: the running cell's (the latest "
                   "`eplcell up`, or --run-dir), or -i IFACE.")
@click.option("-i", "--iface", default=None,
              help="--live on this interface of this namespace (any POWERLINK interface).")
@click.option("--run-dir", type=click.Path(file_okay=False), default=None,
              help="--live: the cell of this run folder.")
@click.option("--every", "every_s", type=click.FloatRange(min=0.1), default=1.0,
              show_default=True, help="--live: seconds per window.")
@click.option("--duration", type=click.FloatRange(min=0.1), default=None,
              help="--live: stop after this many seconds (default: at Ctrl-C).")
def command(file: str | None, as_json: bool, plot_path: str | None, cycle_us: float | None,
            live: bool, iface: str | None, run_dir: str | None, every_s: float,
            duration: float | None) -> None:
    """SoC period and jitter, PReq→PRes per CN, missed PRes, skipped cycles, NMT timeline.

    FILE is a pcap or pcapng capture (tshark/tcpdump/eplcell), raw POWERLINK (EtherType
    0x88AB) or POWERLINK/UDP (port 3819); Ethernet and Linux cooked (SLL/SLL2) link types.
    With --live, the same figures of the running segment every second, until Ctrl-C.
    """
    if live:
        if file or plot_path:
            raise click.UsageError("--live watches a segment: no FILE, no --plot")
        return _live(as_json, cycle_us, iface, run_dir, every_s, duration)
    if file is None:
        raise click.UsageError("give a capture FILE, or --live")
    if iface or run_dir or duration:
        raise click.UsageError("-i, --run-dir and --duration go with --live")
    from epltools.analysis import CaptureError, NoPowerlinkError, analyse

    try:
        report = analyse(file, cycle_us)
    except OSError as exc:
        raise click.ClickException(f"cannot read {file}: {exc.strerror or exc}") from None
    except (CaptureError, NoPowerlinkError) as exc:
        raise click.ClickException(f"{file}: {exc}") from None
    if plot_path:
        from epltools.analysis.plot import plot

        try:
            plot(report, plot_path)
        except OSError as exc:
            raise click.ClickException(f"cannot write {plot_path}: {exc.strerror or exc}")
    if as_json:
        json.dump(report.to_json(), sys.stdout, indent=1, ensure_ascii=False)
        sys.stdout.write("\n")
    else:
        click.echo(report.render())


def _tap(iface: str | None, run_dir: str | None) -> tuple[object, str, float | None]:
    """The socket --live reads, the name it goes by, and the cell's cycle (if known)."""
    from epltools.analysis.live import LiveTap

    try:
        if iface:
            return LiveTap(iface), f"live:{iface}", None
        from eplcell.run_folder import RunFolder, RunFolderError, latest

        folder = RunFolder(run_dir) if run_dir else latest()
        try:
            topo = folder.topology()
        except RunFolderError as exc:
            raise click.UsageError(f"--live: {exc} (start one with `eplcell up`, give "
                                   "--run-dir, or -i IFACE)") from None
        cycle = topo.get("cycle_us")
        if topo.get("transport") == "raw" and topo.get("bridge_netns"):
            from epltools.netns import BRIDGE_IFNAME, NETNS_DIR, enter_netns

            ns = topo["bridge_netns"]
            try:
                with enter_netns(f"{NETNS_DIR}/{ns}"):  # each frame once, entering the bridge
                    tap = LiveTap(None, ingress_only=True, exclude=(BRIDGE_IFNAME, "lo"))
            except FileNotFoundError:
                raise click.ClickException(f"the cell of {folder.path} is not running (no "
                                           f"namespace {ns})") from None
            return tap, f"live:{ns}", cycle
        return LiveTap("lo"), "live:lo (POWERLINK/UDP)", cycle
    except PermissionError as exc:
        raise click.ClickException(str(exc)) from None
    except OSError as exc:
        raise click.ClickException(f"--live: {exc.strerror or exc}") from None


def _live(as_json: bool, cycle_us: float | None, iface: str | None, run_dir: str | None,
          every_s: float, duration: float | None) -> None:
    from epltools.analysis.live import LiveWindows, watch, window_json, window_line

    tap, name, cell_cycle = _tap(iface, run_dir)
    windows = LiveWindows(name, cycle_us or cell_cycle)
    states: dict[int, str] = {}
    stop = {"flag": False}
    old = signal.signal(signal.SIGTERM, lambda *_: stop.update(flag=True))

    def show(w) -> None:
        if as_json:
            sys.stdout.write(json.dumps(window_json(w), ensure_ascii=False) + "\n")
        else:
            sys.stdout.write(window_line(w, states) + "\n")
        sys.stdout.flush()

    if not as_json:
        click.echo(f"watching {name}, a window every {every_s:g} s (Ctrl-C ends)", err=True)
    try:
        watch(tap, windows, show, every_s=every_s, stop=lambda: stop["flag"],
              duration_s=duration)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old)
        tap.close()
