"""`python -m appliances.mn_panel`: the panel, POWERLINK MN 240, with its application (CELL.md §1).

Accepts everything `python -m epltools.bare_node mn` does (so `eplcell up` starts it unchanged) plus the
panel's own options. No zenoh: the panel talks POWERLINK and Modbus/TCP only, so it has no
--zenoh-connect (CELL.md §1 lists no zenoh link for it).
"""
from __future__ import annotations

import logging

import click

from appliances.mn_panel.app import PanelApp, PanelConfig
from appliances.mn_panel.objects import Source
from epl.dll.mn import MnConfig
from epl.device import MnDevice
from epl.runtime.process import cn_specs_from_od, run_mn, setup_process
from appliances.common.node_cli import node_options, node_transport

log = logging.getLogger("mn_panel")
SPEEDS = {"low": 0, "medium": 1, "high": 2}


def _nodes(text: str) -> tuple[int, ...]:
    try:
        nodes = tuple(int(n) for n in text.split(",") if n.strip())
    except ValueError:
        raise click.BadParameter(f"{text!r}: give node IDs like 1,2,3", param_hint="--cns")
    if not nodes or any(not 1 <= n <= 239 for n in nodes) or len(set(nodes)) != len(nodes):
        raise click.BadParameter(f"{text!r}: distinct CN node IDs 1..239", param_hint="--cns")
    return nodes


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@node_options
@click.option("--cns", default="1,2,3", show_default=True, help="node IDs of the CNs")
@click.option("--pres-timeout-us", type=click.IntRange(50, 100_000), default=None,
              help="override 0x1F92 for every CN")
@click.option("--loss-threshold", type=click.IntRange(0, 10_000), default=None,
              help="override 0x1C09 for every CN (DS 301 default: 15)")
@click.option("--control", type=click.Path(dir_okay=False), default=None,
              help="UNIX socket for `eplcell sdo` and friends")
@click.option("--source", type=click.Choice([s.name.lower() for s in Source]), default="event",
              show_default=True, help="where the robot's target comes from (0x2000/1)")
@click.option("--path", "path_", type=click.IntRange(0, 3), default=1, show_default=True,
              help="valve path 1..3 (0: valves off), 0x2000/4")
@click.option("--speed", type=click.Choice(list(SPEEDS)), default="medium", show_default=True)
@click.option("--light/--no-light", default=True, show_default=True)
@click.option("--modbus-host", default=None,
              help="Modbus/TCP server address (default: 127.0.0.1 over UDP, the panel's "
                   "segment address with --transport raw); 'off' for none")
@click.option("--modbus-port", type=click.IntRange(0, 65535), default=5020, show_default=True)
@click.option("--pres-spin-us", type=click.IntRange(0, 10_000), default=0, show_default=True,
              help="busy-poll this long for each PRes before sleeping (see MnConfig)")
# --- HMI (issue 9) ---------------------------------------------------------------------------
@click.option("--hmi-host", default="127.0.0.1", show_default=True,
              help="HMI web server address ('off': no HMI)")
@click.option("--hmi-port", type=click.IntRange(0, 65535), default=8080, show_default=True)
@click.option("--hmi-token-file", type=click.Path(dir_okay=False), default=None,
              help="operator token for HMI changes (created, random, if absent); "
                   "without it the HMI is view only")
@click.option("--hmi-socket", type=click.Path(dir_okay=False), default=None,
              help="the HMI on this UNIX socket too (with --hmi-host off: only there)")
def main(kind, iface, udp_base, cycle_us, duration, status_file, rt, cpu, log_level, cns,
         pres_timeout_us, loss_threshold, control, source, path_, speed, light, modbus_host,
         modbus_port, pres_spin_us, hmi_host, hmi_port, hmi_token_file, hmi_socket) -> None:
    """The Power Panel: MN 240, source select, IK, drive and I/O commands, Modbus server."""
    setup_process(log_level, rt, cpu)
    nodes = _nodes(cns)
    if modbus_host is None:
        from appliances.mn_panel.modbus_server import default_host

        modbus_host = default_host(netns=kind == "raw")
    cfg = PanelConfig(source=Source[source.upper()], path=path_, speed=SPEEDS[speed],
                      light=int(light), modbus_host=None if modbus_host == "off" else modbus_host,
                      modbus_port=modbus_port)
    try:
        app = PanelApp(cfg, nodes)
    except (ValueError, KeyError) as exc:
        raise click.UsageError(str(exc))
    od = app.build_od(cycle_us)
    for n in nodes:
        if pres_timeout_us is not None:
            od.set(0x1F92, n, pres_timeout_us * 1000)
        if loss_threshold is not None:
            od.set(0x1C09, n, loss_threshold)
    try:
        app.start_modbus()
    except OSError as exc:
        raise click.ClickException(f"Modbus/TCP server: {exc}")
    if hmi_host != "off" or hmi_socket:
        try:
            app.start_hmi(None if hmi_host == "off" else hmi_host, hmi_port, hmi_token_file,
                          hmi_socket)
        except OSError as exc:
            raise click.ClickException(f"--hmi-token-file: {exc}")
    t = node_transport(kind, 240, iface, (240, *nodes), udp_base)
    app.start_status(status_file)
    try:
        device = MnDevice(app.wrap_transport(t), cn_specs_from_od(od, nodes),
                          MnConfig(cycle_us=cycle_us, pres_spin_us=pres_spin_us), od)
        app.attach(device)
        run_mn(device, duration=duration, status_file=status_file, control=control)
    finally:
        app.stop()


if __name__ == "__main__":
    main(prog_name="python -m appliances.mn_panel")
