"""`python -m appliances.mn_panel`: the panel, POWERLINK MN 240, with its application
(docs/DESIGN.md, "Hosts and links").

Accepts every MN option `python -m epltools.bare_node mn` does (both take them from
appliances.common.node_cli, so `eplcell up` starts either the same way) plus the panel's own.
No zenoh: the panel talks POWERLINK and Modbus/TCP only, so it has no --zenoh-connect.
"""
from __future__ import annotations

import click

from appliances.common.node_cli import MnOptions, mn_options
from appliances.mn_panel.app import PanelApp, PanelConfig
from appliances.mn_panel.objects import Motion, Source
from epl.device import MnDevice
from epl.boot import BootTimes
from epl.dll.mn import MnConfig
from epl.runtime.process import cn_specs_from_od, run_mn

SPEEDS = {"low": 0, "medium": 1, "high": 2}


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@mn_options
@click.option("--source", type=click.Choice([s.name.lower() for s in Source]), default="event",
              show_default=True, help="where the robot's target comes from (0x2000/1)")
@click.option("--path", "path_", type=click.IntRange(0, 3), default=1, show_default=True,
              help="valve path 1..3 (0: valves off), 0x2000/4")
@click.option("--speed", type=click.Choice(list(SPEEDS)), default="medium", show_default=True)
@click.option("--light/--no-light", default=True, show_default=True)
@click.option("--motion", type=click.Choice([m.name.lower() for m in Motion]), default="cyclic",
              show_default=True,
              help="how the drive follows the targets (0x2000/12): cyclic synchronous position "
                   "from the panel's set-point generator, or a profile position target each")
@click.option("--modbus-host", default=None,
              help="Modbus/TCP server address (default: 127.0.0.1 over UDP, the panel's "
                   "segment address with --transport raw); 'off' for none")
@click.option("--modbus-port", type=click.IntRange(0, 65535), default=5020, show_default=True)
@click.option("--pres-spin-us", type=click.IntRange(0, 10_000), default=0, show_default=True,
              help="busy-poll this long for each PRes before sleeping (see MnConfig)")
@click.option("--hmi-host", default="127.0.0.1", show_default=True,
              help="HMI web server address ('off': no HMI)")
@click.option("--hmi-port", type=click.IntRange(0, 65535), default=8080, show_default=True)
@click.option("--hmi-token-file", type=click.Path(dir_okay=False), default=None,
              help="operator token for HMI changes (created, random, if absent); "
                   "without it the HMI is view only")
@click.option("--hmi-socket", type=click.Path(dir_okay=False), default=None,
              help="the HMI on this UNIX socket too (with --hmi-host off: only there)")
def main(source, path_, speed, light, motion, modbus_host, modbus_port, pres_spin_us, hmi_host,
         hmi_port, hmi_token_file, hmi_socket, **node) -> None:
    """The Power Panel: MN 240, source select, IK, drive and I/O commands, Modbus server."""
    opts = MnOptions.take(node).with_cell_pres_timeout()
    opts.setup_process()
    if modbus_host is None:
        from appliances.mn_panel.modbus_server import default_host

        modbus_host = default_host(netns=opts.kind == "raw")
    cfg = PanelConfig(source=Source[source.upper()], path=path_, speed=SPEEDS[speed],
                      light=int(light), motion=Motion[motion.upper()],
                      modbus_host=None if modbus_host == "off" else modbus_host,
                      modbus_port=modbus_port)
    try:
        app = PanelApp(cfg, opts.cns)
    except (ValueError, KeyError) as exc:
        raise click.UsageError(str(exc))
    od = app.build_od(opts.cycle_us)
    opts = opts.configure(od, keep_pdo=True)
    try:
        app.start_modbus()
    except OSError as exc:
        raise click.ClickException(f"Modbus/TCP server: {exc}")
    hmi = None
    if hmi_host != "off" or hmi_socket:
        from appliances.mn_panel.hmi.server import start_hmi

        try:
            hmi = start_hmi(app, None if hmi_host == "off" else hmi_host, hmi_port,
                            hmi_token_file, hmi_socket)
        except OSError as exc:
            raise click.ClickException(f"--hmi-token-file: {exc}")
    t = opts.mn_transport()
    app.start_status(opts.status_file)
    try:
        device = MnDevice(t, cn_specs_from_od(od, opts.cns),
                          MnConfig(cycle_us=opts.cycle_us, pres_spin_us=pres_spin_us,
                                   boot_times=BootTimes.from_od(od)), od)
        app.attach(device)
        run_mn(device, duration=opts.duration, status_file=opts.status_file,
               control=opts.control)
    finally:
        if hmi is not None:
            hmi.stop()
        app.stop()


if __name__ == "__main__":
    main(prog_name="python -m appliances.mn_panel")
