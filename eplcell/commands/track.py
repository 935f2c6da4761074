"""`eplcell track REC -o pos.csv [--plot pos.png]`: LDSI + tracker on a recording, no truth needed.

The recording goes through the camera node's chain in its 1 ms batches (hot-pixel mask, LDSI,
tracker); the positions go to a CSV (t_us, x_px, y_px, neighbours). The same tracker also runs on
the events before LDSI, so the output says whether the filtered stream still carries the object:
the two tracks' agreement and how much of the time each has a fresh position.
"""
from __future__ import annotations


import click

from appliances.cn_camera.presets import DEFAULT_PRESET, PRESETS
from appliances.cn_camera.tracker import TRACKER_LIMITS, TrackerParams
from eplcell.commands.ldsi import build_params, echo_report_json, preset_table, presets_option
from eplcell.commands.output_file import OutputFile
from eplcell.progress import progress_bar


@click.command("track")
@click.argument("input_path", metavar="REC",
                type=click.Path(exists=True, dir_okay=False, readable=True))
@click.option("-o", "--output", "output_path", required=True, type=OutputFile(),
              help="Positions as CSV: t_us,x_px,y_px,neighbours.")
@click.option("--plot", "plot_path", type=OutputFile(), default=None,
              help="Also draw the track (PNG).")
@click.option("--preset", type=click.Choice(list(PRESETS)), default=DEFAULT_PRESET,
              show_default=True, help="LDSI filtering level.")
@click.option("--set", "settings", multiple=True, metavar="NAME=VALUE",
              help="Override an LDSI parameter, as in eplcell ldsi. Repeatable.")
@click.option("--mode", type=click.Choice(["fresh", "paper"]), default="fresh", show_default=True,
              help="fresh: the fresh mode (Tracker_Mode_U8 = 1); paper: consecutive windows of "
                   "--window events.")
@click.option("--window", type=click.IntRange(TRACKER_LIMITS["window"].min,
                                               TRACKER_LIMITS["window"].max), default=None,
              help="Events per window [default: the node's, 20].")
@click.option("--centroid", type=click.IntRange(0, TRACKER_LIMITS["centroid"].max), default=None,
              help="px round the winner that count for the position [default: 16 fresh, 0 "
                   "paper].")
@click.option("--ball-radius", type=click.FloatRange(0, 255 / 16), default=None,
              help="px; the circle fitted (0: weighted mean) [default: the node's 6.375 px on a "
                   "128×128 sensor, else 0].")
@click.option("--hot-learn-ms", type=click.IntRange(0, 60_000), default=2000, show_default=True,
              help="The hot-pixel mask learns this long (0: no mask).")
@click.option("--width", type=click.IntRange(3, 32767), default=None,
              help="Sensor width when the file does not record it [default: 128].")
@click.option("--height", type=click.IntRange(3, 32767), default=None,
              help="Sensor height when the file does not record it [default: 128].")
@presets_option
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
def command(input_path: str, output_path: str, plot_path: str | None, preset: str,
            settings: tuple[str, ...], mode: str, window: int | None, centroid: int | None,
            ball_radius: float | None, hot_learn_ms: int, width: int | None, height: int | None,
            presets_for: str, as_json: bool) -> None:
    """Track the object of an event recording (AEDAT 4 / 3.1 / 2.0, .npy, .npz, CSV)."""

    from appliances.cn_camera.offline import plot_track, track_recording, write_track_csv
    from appliances.common.recordings import RecordingError

    table_name, table = preset_table(presets_for, input_path)
    params = build_params(preset, settings, table)
    node = TrackerParams()
    changes = {"mode": 1 if mode == "fresh" else 0}
    if mode == "paper":
        changes.update(min_neighbours=0, centroid=0)
    else:
        changes.update(centroid=16)
    if window is not None:
        changes["window"] = window
    if centroid is not None:
        changes["centroid"] = centroid
    tp = node.replace(**changes)
    with progress_bar(input_path, "tracking") as progress:
        try:
            if ball_radius is None:  # the node's ball on the node's sensor, else no circle
                from appliances.common.recordings import open_events

                r = open_events(input_path)
                w, h = r.width or width or 128, r.height or height or 128
                ours = (w, h) == (128, 128)
                ball16 = node.ball_radius16 if ours else 0
            else:
                ours, ball16 = False, round(ball_radius * 16)
            # the speed limit is the plant's ball's on the plant's sensor: off for any other
            tp = tp.replace(ball_radius16=ball16,
                            max_speed_px_s=node.max_speed_px_s if ours else 0)
            report, track, track_raw = track_recording(input_path, params, tp, width=width,
                                                       height=height, hot_learn_ms=hot_learn_ms,
                                                       progress=progress)
            sub = tp.mode == 1 or tp.centroid > 0
            write_track_csv(output_path, track, sub)
            if plot_path:
                plot_track(plot_path, report, track, track_raw, sub)
        except RecordingError as exc:
            raise click.ClickException(str(exc)) from None
    if as_json:
        echo_report_json(preset, table_name, report)
        return
    a = report.agreement_px

    def f(v):
        return "-" if v is None else f"{v:.1f}"

    click.echo(f"input      {report.input}  ({report.width}×{report.height}, sensor size from "
               f"{report.sensor_from}), {report.duration_s:.2f} s")
    click.echo(f"events     {report.events_in:,} in, {report.events_out:,} out of LDSI "
               f"({preset}, {table_name} set): reduction {100 * report.reduction:.1f} %; "
               f"{report.hot_pixels} hot pixel(s) masked")
    click.echo(f"positions  {report.positions:,} on LDSI's output, {report.positions_raw:,} on "
               f"the raw events; fresh (≤ 50 ms) {100 * report.coverage:.0f} % / "
               f"{100 * report.coverage_raw:.0f} % of the time")
    click.echo(f"agreement  LDSI track to the raw track: p50 {f(a['p50'])} px, "
               f"p95 {f(a['p95'])} px")
    if report.dropped or report.skips:
        click.echo("skipped    " + ", ".join(f"{k.replace('_', ' ')} {v:,}"
                                             for k, v in report.skips.items()))
    click.echo(f"positions: {output_path}" + (f" (+ {plot_path})" if plot_path else ""))
