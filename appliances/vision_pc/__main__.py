"""`python -m appliances.vision_pc`: the frame-camera PC (see process.py)."""
from __future__ import annotations

import json
import logging
import signal
import sys
import time

import click

from appliances.common import bus
from appliances.common import modbus_map as mm
from appliances.common.node_cli import endpoints as _endpoints


def _snapshot(vp) -> dict:
    st, ln = vp.stats, vp.link.stats
    return {"frames": st.frames, "overwritten": st.overwritten, "bad_frames": st.bad_frames,
            "status": st.status, "param_updates": st.param_updates,
            "proc_ms_p50": st.proc_ns.summary(per=1e6)["p50"] if len(st.proc_ns) else None,
            "algorithm": st.algorithm(),
            "link": {"connected": vp.link.connected, "exchanges": ln.exchanges, "connects": ln.connects,
                     "connect_failures": ln.connect_failures, "drops": ln.drops, "skipped": ln.skipped,
                     "exceptions": ln.exceptions},
            "params": vp.pipeline.params.as_raw(), "zenoh": {"gaps": vp.sub.stats.gaps,
                                                             "malformed": vp.sub.stats.malformed}}


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--connect", multiple=True, default=[bus.PLANT_ENDPOINT], show_default=True,
              callback=_endpoints, help="zenoh endpoint of the plant (repeatable)")
@click.option("--modbus-host", default="127.0.0.1", show_default=True, help="the panel's address")
@click.option("--modbus-port", type=click.IntRange(1, 65535), default=mm.DEFAULT_PORT, show_default=True)
@click.option("--unit-id", type=click.IntRange(0, 255), default=mm.UNIT_ID, show_default=True)
@click.option("--duration", type=click.FloatRange(min=0.0, min_open=True), default=None,
              help="stop after this many seconds (default: until SIGINT/SIGTERM)")
@click.option("--status-file", type=click.Path(dir_okay=False), default=None,
              help="write counters as JSON here a few times a second")
@click.option("--log-level", type=click.Choice(["debug", "info", "warning", "error"]), default="info",
              show_default=True)
def main(connect: list[str], modbus_host: str, modbus_port: int, unit_id: int, duration: float | None,
         status_file: str | None, log_level: str) -> None:
    """Run the vision PC: frames from zenoh, blob pipeline, result to the panel over Modbus/TCP."""
    import cv2

    from appliances.vision_pc.modbus_client import PanelLink
    from appliances.vision_pc.process import VisionProcess
    from epl.runtime.status import StatusWriter

    logging.basicConfig(level=log_level.upper(), format="%(asctime)s vision_pc %(levelname)s %(message)s")
    cv2.setNumThreads(1)  # 2 shared cores: OpenCV's worker threads only add contention
    session = bus.client_session(connect=connect)
    link = PanelLink(modbus_host, modbus_port, unit_id=unit_id)
    vp = VisionProcess(session, link)
    signal.signal(signal.SIGTERM, lambda *_: vp.stop.set())
    signal.signal(signal.SIGINT, lambda *_: vp.stop.set())
    status = StatusWriter(status_file, lambda: _snapshot(vp))
    status.start()
    click.echo(f"vision_pc: frames from {', '.join(connect)}, panel {modbus_host}:{modbus_port} "
               f"unit {unit_id}", err=True)
    t0 = time.monotonic()
    try:
        vp.run(duration)
    finally:
        status.stop()
        vp.close()
        session.close()
    report = {**_snapshot(vp), "wall_s": round(time.monotonic() - t0, 3)}
    click.echo(json.dumps(report), err=True)


if __name__ == "__main__":
    main()
    sys.exit(0)
