"""`eplcell ldsi INPUT -o OUTPUT`: filter a recording with LDSI offline and show the reduction."""
from __future__ import annotations

import json
import re

import click

from typing import Mapping

from appliances.cn_camera.ldsi import LDSI_LIMITS, LdsiParams
from appliances.cn_camera.presets import DEFAULT_PRESET, PRESETS
from eplcell.commands.output_file import OutputFile
from eplcell.progress import progress_bar

_TIME_UNITS = {"us": 1, "ms": 1000, "s": 1_000_000}


def parse_setting(text: str) -> tuple[str, int]:
    """NAME=VALUE with NAME an LDSI parameter; MTR takes us (default), ms or s."""
    name, sep, value = text.partition("=")
    name = name.strip().upper()
    if not sep or name not in LDSI_LIMITS:
        raise click.BadParameter(f"{text!r}: expected NAME=VALUE with NAME one of "
                                 f"{', '.join(LDSI_LIMITS)}", param_hint="--set")
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*(us|ms|s)?\s*", value)
    if m is None or (m.group(2) and name != "MTR") or ("." in m.group(1) and not m.group(2)):
        unit = " (MTR may end in us, ms or s)" if name == "MTR" else ""
        raise click.BadParameter(f"{text!r}: {name} needs an integer{unit}", param_hint="--set")
    number = float(m.group(1)) * _TIME_UNITS[m.group(2) or "us"]
    if number != int(number):
        raise click.BadParameter(f"{text!r}: not a whole number of µs", param_hint="--set")
    return name, int(number)


def build_params(preset: str, settings: tuple[str, ...],
                 table: Mapping[str, LdsiParams] = PRESETS) -> LdsiParams:
    changes = dict(parse_setting(s) for s in settings)
    try:
        return table[preset].replace(**changes)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--set") from None


def preset_table(choice: str, path: str) -> tuple[str, Mapping[str, LdsiParams]]:
    """The preset set --presets-for names; "auto": the recording's sensor's own, if shipped."""
    from appliances.cn_camera.presets import SENSOR_PRESETS, presets_for
    from appliances.common.recordings import RecordingError, open_events

    if choice != "auto":
        return choice, SENSOR_PRESETS[choice]
    try:
        sensor = open_events(path).sensor
    except RecordingError as exc:
        raise click.ClickException(str(exc)) from None
    return presets_for(sensor)


def echo_report_json(preset: str, table_name: str, report) -> None:
    """A recording's report as JSON, headed by the preset and the set it came from."""
    click.echo(json.dumps({"preset": preset, "presets_for": table_name, **report.as_dict()},
                          indent=2))


def presets_option(f):
    from appliances.cn_camera.presets import SENSOR_PRESETS

    return click.option(
        "--presets-for", "presets_for", default="auto", show_default=True,
        type=click.Choice(["auto", *SENSOR_PRESETS]),
        help="Which sensor's preset set: auto takes the recording's sensor's own where one is "
             "shipped (e.g. dvxplorer), else the plant's.")(f)


@click.command("ldsi")
@click.argument("input_path", metavar="INPUT",
                type=click.Path(exists=True, dir_okay=False, readable=True))
@click.option("-o", "--output", "output_path", required=True, type=OutputFile(),
              help="Output file: .aedat4, .aedat (AEDAT 2.0), .npy, .npz or .csv (by "
                   "extension).")
@click.option("--preset", type=click.Choice(list(PRESETS)), default=DEFAULT_PRESET,
              show_default=True, help="Filtering level.")
@click.option("--set", "settings", multiple=True, metavar="NAME=VALUE",
              help="Override one parameter of the preset, e.g. --set ERCO=3 --set MTR=5ms "
                   "(MTR in us unless it ends in ms or s). Repeatable.")
@click.option("--width", type=click.IntRange(3, 32767), default=None,
              help="Sensor width when the file does not record it [default: 128].")
@click.option("--height", type=click.IntRange(3, 32767), default=None,
              help="Sensor height when the file does not record it [default: 128].")
@click.option("--split-polarity", is_flag=True,
              help="Separate layers for ON and OFF events (default: polarity ignored).")
@presets_option
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def command(input_path: str, output_path: str, preset: str, settings: tuple[str, ...],
            width: int | None, height: int | None, split_polarity: bool, presets_for: str,
            as_json: bool) -> None:
    """Filter an event recording (AEDAT 4, AEDAT 2.0 / 3.1 .aedat, .npy, .npz or CSV
    t,x,y,p) with LDSI."""

    from appliances.cn_camera.offline import filter_recording
    from appliances.common.recordings import RecordingError, format_of

    table_name, table = preset_table(presets_for, input_path)
    params = build_params(preset, settings, table)
    try:
        format_of(output_path)
    except RecordingError as exc:
        raise click.BadParameter(str(exc), param_hint="-o/--output") from None

    with progress_bar(input_path, "filtering") as progress:
        try:
            report = filter_recording(input_path, output_path, params, width, height,
                                      split_polarity, progress)
        except RecordingError as exc:
            raise click.ClickException(str(exc)) from None

    if as_json:
        echo_report_json(preset, table_name, report)
        return
    p = report.params
    click.echo(f"input      {report.input}  ({report.width}×{report.height}, sensor size from "
               f"{report.sensor_from})")
    click.echo(f"output     {report.output}")
    click.echo(f"preset     {preset} ({table_name} set): "
               + " ".join(f"{k}={v}" for k, v in p.items()))
    click.echo(f"events in  {report.events_in:,}")
    click.echo(f"events out {report.events_out:,}")
    click.echo(f"reduction  {100 * report.reduction:.1f} %")
    click.echo(f"throughput {report.events_per_s / 1e6:.1f} M events/s filtering, "
               f"{report.events_in / report.total_s / 1e6:.2f} M events/s with file I/O")
    if report.dropped or report.border:
        click.echo(f"dropped    {report.dropped:,} malformed record(s); {report.border:,} on the "
                   "sensor border (no Dlayer unit)")
    if report.skips:
        click.echo("skipped    " + ", ".join(f"{k.replace('_', ' ')} {v:,}"
                                             for k, v in report.skips.items()))
