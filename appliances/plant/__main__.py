"""`python -m appliances.plant`: run the plant process (see process.py).

The plant has no path or speed option on purpose: valves come from the I/O node on
cell/io/outputs, as the real table only obeys its valves.
"""
from __future__ import annotations

import json
import resource
import signal
import sys
import time

import click

from appliances.common import bus
from appliances.common.node_cli import endpoints as _endpoints

#: the world must keep real time or every sensor stamp ages (a starved plant ran seconds
#: behind in the whole cell under --rt nodes); a PReq still goes first (nodes: 80)
RT_PRIORITY = 70


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--seed", type=int, default=0, show_default=True, help="makes the run repeatable")
@click.option("--speed-factor", type=click.FloatRange(min=0.01, max=100.0), default=1.0,
              show_default=True, help="plant seconds per wall-clock second")
@click.option("--listen", multiple=True, default=[bus.PLANT_ENDPOINT], show_default=True,
              callback=_endpoints, help="zenoh endpoint to listen on (repeatable)")
@click.option("--connect", multiple=True, default=[], callback=_endpoints,
              help="zenoh endpoint to connect to (repeatable)")
@click.option("--duration", type=click.FloatRange(min=0.0, min_open=True), default=None,
              help="stop after this many plant seconds (default: run until SIGINT/SIGTERM)")
@click.option("--frames/--no-frames", default=True, show_default=True,
              help="render and publish the frame camera")
@click.option("--light/--no-light", default=True, show_default=True,
              help="table light state until the I/O node says otherwise")
@click.option("--rt", is_flag=True,
              help=f"SCHED_FIFO {RT_PRIORITY}: below the POWERLINK nodes, above everything else")
@click.option("--events-from", "events_from", type=click.Path(exists=True, dir_okay=False),
              default=None, help="publish this recording's events (real time, looping) instead "
                                 "of the simulated event camera's (appliances/plant/replay.py)")
def main(seed: int, speed_factor: float, listen: list[str], connect: list[str],
         duration: float | None, frames: bool, light: bool, rt: bool,
         events_from: str | None) -> None:
    """Run the plant: ball, valves, light, robot, event and frame cameras, on zenoh."""
    from appliances.plant.core import Plant, PlantConfig, warm_up
    from appliances.plant.process import PlantProcess
    from epl.clock import now_ns

    replay = None
    if events_from:
        from appliances.common.recordings import RecordingError
        from appliances.plant.replay import load

        try:
            replay, info = load(events_from)
        except (RecordingError, ValueError) as exc:
            raise click.ClickException(f"--events-from: {exc}") from None
        click.echo(f"plant: events from {json.dumps(info)}", err=True)
    from epl.runtime.realtime import apply_realtime, disable_transparent_hugepages

    # the plant's event and frame buffers are the cell's large numpy arrays, the ones numpy
    # asks huge pages for, and khugepaged's collapsing them stalled the nodes' cores: off
    # before any is made, with or without --rt
    disable_transparent_hugepages()
    warm_up()
    if rt:  # before zenoh starts its threads: they inherit the policy
        click.echo(f"plant: {apply_realtime(RT_PRIORITY)}", err=True)
    session = bus.plant_session(listen=listen, connect=connect)
    plant = Plant(seed=seed, config=PlantConfig(frames=frames, light_on=light), t0_ns=now_ns())
    proc = PlantProcess(plant, session, replay=replay)
    signal.signal(signal.SIGTERM, lambda *_: proc.stop.set())
    signal.signal(signal.SIGINT, lambda *_: proc.stop.set())
    click.echo(f"plant: seed {seed}, listening on {', '.join(listen) or '-'}, "
               f"speed factor {speed_factor}", err=True)
    cpu0, wall0 = time.process_time(), time.monotonic()
    try:
        st = proc.run(duration, speed_factor)
    finally:
        proc.close()
        session.close()
    wall = time.monotonic() - wall0
    report = {**st.__dict__, "wall_s": round(wall, 3),
              **({"replayed": replay.published, "replay_loops": replay.loops} if replay else {}),
              "cpu_share": round((time.process_time() - cpu0) / wall, 4) if wall else None,
              "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    click.echo(json.dumps(report), err=True)


if __name__ == "__main__":
    main()
    sys.exit(0)
