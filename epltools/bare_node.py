"""Bare POWERLINK nodes for segment tests and benchmarks: `python -m epltools.bare_node mn|cn`.

A bare node is the stack's MN or CN with the standard communication objects and no
application: what the segment tests, the transport and scale benchmarks and interoperability
runs need. The appliances start their nodes with the same runtime (epl.runtime.process).
"""
from __future__ import annotations

import click

from appliances.common.node_cli import node_options, node_transport
from epl.device import CnDevice, MnDevice
from epl.dll.cn import CnConfig
from epl.boot import BootTimes
from epl.dll.mn import MnConfig
from epl.profiles import node_profile
from epl.runtime.process import (cn_specs_from_od, identity_from_od, run_cn, run_mn,
                                 setup_process)


@click.group()
def cli() -> None:
    """Run one bare POWERLINK node."""


@cli.command("mn")
@node_options
@click.option("--cns", default="1,2,3", help="node IDs of the CNs; N=any (no identity check) "
              "or N=VENDOR:PRODUCT for a foreign device")
@click.option("--pres-timeout-us", type=click.IntRange(50, 100_000), default=None,
              help="override 0x1F92 for every CN")
@click.option("--loss-threshold", type=click.IntRange(0, 10_000), default=None,
              help="override 0x1C09 for every CN (DS 301 default: 15)")
@click.option("--control", type=click.Path(dir_okay=False), default=None,
              help="UNIX socket for `eplcell sdo` and friends")
@click.option("--cdc", type=click.Path(dir_okay=False, exists=True), default=None,
              help="boot from this CDC (mnobd.cdc): its CNs, cycle and each CN's DCF")
def mn_cmd(kind, iface, udp_base, cycle_us, duration, status_file, rt, cpu, log_level, cns,
           pres_timeout_us, loss_threshold, control, cdc) -> None:
    setup_process(log_level, rt, cpu)
    from eplcell.commands.cdc import parse_cns

    foreign = {n: i for n, i in parse_cns(cns).items()
               if any(t.strip().startswith(f"{n}=") for t in cns.split(","))}
    nodes = tuple(parse_cns(cns))
    od = node_profile("mn").object_dictionary()
    od.set(0x1006, 0, cycle_us)
    for n, ident in foreign.items():  # N=any / N=VENDOR:PRODUCT: a foreign device, optional
        vendor, product = ident if ident else (0, 0)
        for index, v in ((0x1F84, 0), (0x1F85, vendor), (0x1F86, product), (0x1F87, 0),
                         (0x1F88, 0)):
            od.set(index, n, v)
        od.set(0x1F81, n, 0x8000_0007)
    if cdc:
        from epl.cdc import CdcError, load_into_mn

        try:
            nodes = load_into_mn(od, cdc)
        except (CdcError, OSError) as exc:
            raise click.ClickException(f"--cdc: {exc}")
        cycle_us = int(od.get(0x1006))
    for n in nodes:
        if pres_timeout_us is not None:
            od.set(0x1F92, n, pres_timeout_us * 1000)
        if loss_threshold is not None:
            od.set(0x1C09, n, loss_threshold)
    t = node_transport(kind, 240, iface, (240, *nodes), udp_base)
    device = MnDevice(t, cn_specs_from_od(od, nodes), MnConfig(
        cycle_us=cycle_us, boot_times=BootTimes.from_od(od)), od)
    run_mn(device, duration=duration, status_file=status_file, control=control)


@cli.command("cn")
@node_options
@click.option("--node-id", type=click.IntRange(1, 239), required=True)
@click.option("--members", default="240,1,2,3")
@click.option("--loss-threshold", type=click.IntRange(0, 10_000), default=None,
              help="override 0x1C0B/3 (DS 301 default: 15)")
def cn_cmd(kind, iface, udp_base, cycle_us, duration, status_file, rt, cpu, log_level, node_id,
           members, loss_threshold) -> None:
    setup_process(log_level, rt, cpu)
    layout = None
    try:
        profile = node_profile(node_id)
        from eplcell.appliance_profiles import APPLIANCE_OF

        app = APPLIANCE_OF.get(profile.name)
        if app is not None and app != "mn_panel":
            # the appliance's process data (objects and default mapping), no application:
            # what a configuration tool (a CDC's DCF) finds on that node
            import importlib

            layout = importlib.import_module(f"appliances.{app}.process_data").LAYOUT
            profile = layout.cn_profile(profile)
    except KeyError:  # a CN the cell does not know: the standard communication objects only
        from epl.profiles import IDENTITIES, NodeProfile, cn_communication

        ident = IDENTITIES["camera"]
        profile = NodeProfile(f"cn{node_id}", node_id, ident,
                              tuple(cn_communication(node_id, ident)))
    od = profile.object_dictionary()
    if layout is not None:
        layout.configure_cn(od)
    od.set(0x1006, 0, cycle_us)
    if loss_threshold is not None:
        od.set(0x1C0B, 3, loss_threshold)
    t = node_transport(kind, node_id, iface, tuple(int(n) for n in members.split(",")),
                            udp_base)
    cfg = CnConfig(node_id, cycle_us=cycle_us, identity=identity_from_od(od))
    run_cn(CnDevice(t, cfg, od), duration=duration, status_file=status_file)


if __name__ == "__main__":
    cli()
