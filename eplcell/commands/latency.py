"""`eplcell latency FILE`: the per-cycle analysis users otherwise do in Wireshark."""
from __future__ import annotations

import json
import sys

import click


@click.command()
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the report as one JSON object.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False),
              help="Write jitter and response-time histograms to this PNG.")
@click.option("--cycle-us", type=click.FloatRange(min=0, min_open=True),
              help="Configured cycle time (0x1006) in µs; default: the median SoC period.")
def command(file: str, as_json: bool, plot_path: str | None, cycle_us: float | None) -> None:
    """SoC period and jitter, PReq→PRes per CN, missed PRes, skipped cycles, NMT timeline.

    FILE is a pcap or pcapng capture (tshark/tcpdump/eplcell), raw POWERLINK (EtherType
    0x88AB) or POWERLINK/UDP (port 3819); Ethernet and Linux cooked (SLL/SLL2) link types.
    """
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
