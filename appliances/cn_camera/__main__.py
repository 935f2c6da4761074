"""`python -m appliances.cn_camera`: the event camera, POWERLINK CN 1 (CELL.md §1, §2).

Subscribes the plant's events on zenoh (``cell/plant/events``), filters them with LDSI, tracks
the ball and sends position, stamp and counters in its PRes (appliances/cn_camera/
process_data.py); the MN steers it through the PReq (enable, reset) and sets the LDSI and
tracker parameters by SDO (appliances/cn_camera/params.py). Besides the node's status file it
writes ``<name>.app.json`` (filter counters, per-batch cost) next to it.
"""
from __future__ import annotations

import logging

import click

from appliances.common.node_cli import node_options

log = logging.getLogger("cn_camera")


from appliances.common.cn_cli import endpoints as _endpoints  # noqa: E402


def app_status_path(status_file: str | None) -> str | None:
    """``x.status.json`` -> ``x.app.json`` (the application's figures beside the node's)."""
    if not status_file:
        return None
    if status_file.endswith(".status.json"):
        return status_file[:-len(".status.json")] + ".app.json"
    return status_file + ".app.json"


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@node_options
@click.option("--node-id", type=click.IntRange(1, 239), default=1, show_default=True)
@click.option("--members", default="240,1,2,3", show_default=True,
              help="node IDs on the segment (--transport udp)")
@click.option("--loss-threshold", type=click.IntRange(0, 10_000), default=None,
              help="override 0x1C0B/3 (DS 301 default: 15)")
@click.option("--zenoh-connect", multiple=True, default=["tcp/127.0.0.1:7447"],
              show_default=True, callback=_endpoints,
              help="zenoh endpoint to connect to, the plant's (repeatable)")
@click.option("--zenoh-listen", multiple=True, default=[], callback=_endpoints,
              help="zenoh endpoint to listen on (repeatable; default: zenoh's own)")
@click.option("--tracker-mode", type=click.Choice(["fresh", "paper"]), default=None,
              help="Tracker_Mode_U8 (0x2027) at power-up [default: the dictionary's, paper]")
def main(kind, iface, udp_base, cycle_us, duration, status_file, rt, cpu, log_level, node_id,
         members, loss_threshold, zenoh_connect, zenoh_listen, tracker_mode) -> None:
    """Run the event camera CN: zenoh events -> LDSI -> tracker -> PRes."""
    from appliances.cn_camera import process_data
    from appliances.cn_camera.node import CameraApp, CameraNodeHooks, warm_up
    from appliances.common import bus
    from epl.device import CnDevice
    from epl.dll.cn import CnConfig
    from epl.runtime.status import StatusWriter
    from epl.runtime.process import identity_from_od, run_cn, setup_process
    from appliances.common.node_cli import node_transport

    try:
        member_ids = tuple(int(n) for n in members.split(",") if n)
    except ValueError:
        raise click.BadParameter(f"{members!r} is not a list of node IDs like 240,1,2,3",
                                 param_hint="--members") from None
    setup_process(log_level, rt, cpu)
    warm_up()  # numba kernels compiled/loaded before the first cycle, not in it
    process_data.register()
    od = process_data.object_dictionary()
    od.set(0x1006, 0, cycle_us)
    if tracker_mode is not None:
        from appliances.cn_camera.params import TRACKER_INDEX

        od.set(TRACKER_INDEX["mode"], 0, 1 if tracker_mode == "fresh" else 0)
    if loss_threshold is not None:
        od.set(0x1C0B, 3, loss_threshold)
    app = CameraApp(od)
    try:
        session = bus.open_session(listen=zenoh_listen or None, connect=zenoh_connect)
    except Exception as exc:  # zenoh refuses an endpoint it cannot parse or bind
        raise click.ClickException(f"zenoh session: {exc}") from None
    sub = bus.BusSubscriber(session, bus.Key.EVENTS, app.on_message)
    app.bus_stats = sub.stats
    app_status = StatusWriter(app_status_path(status_file), app.snapshot)
    t = node_transport(kind, node_id, iface, member_ids, udp_base)
    cfg = CnConfig(node_id, cycle_us=cycle_us, identity=identity_from_od(od))
    device = CnDevice(t, cfg, od)
    CameraNodeHooks(app).attach(device)

    log.info("cn_camera: node %d, zenoh %s, LDSI %s", node_id, ", ".join(zenoh_connect),
             app.ldsi.params)
    app_status.start()
    try:
        run_cn(device, duration=duration, status_file=status_file)
    finally:
        app_status.stop()
        sub.close()
        session.close()
    log.info("cn_camera: %s", {k: v for k, v in app.snapshot().items() if k != "ldsi"})


if __name__ == "__main__":
    main(prog_name="python -m appliances.cn_camera")
