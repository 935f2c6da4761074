"""Bare POWERLINK nodes for segment tests and benchmarks: `python -m epltools.bare_node mn|cn`.

A bare node is the stack's MN or CN with the standard communication objects and no
application: what the segment tests, the transport and scale benchmarks and interoperability
runs need. The appliances start their nodes with the same runtime (epl.runtime.process) and
the same options (appliances.common.node_cli).
"""
from __future__ import annotations

import click

from appliances.common.node_cli import CnOptions, MnOptions, cn_options, mn_options
from epl.device import CnDevice, MnDevice
from epl.dll.cn import CnConfig
from epl.boot import BootTimes
from epl.dll.mn import MnConfig
from epl.od import ObjectDictionary
from epl.profiles import node_profile
from epl.runtime.process import cn_specs_from_od, identity_from_od, run_cn, run_mn


@click.group()
def cli() -> None:
    """Run one bare POWERLINK node."""


@cli.command("mn")
@mn_options
def mn_cmd(**kwargs) -> None:
    opts = MnOptions.take(kwargs)
    opts.setup_process()
    od = node_profile("mn").object_dictionary()
    opts = opts.configure(od)
    device = MnDevice(opts.mn_transport(), cn_specs_from_od(od, opts.cns),
                      MnConfig(cycle_us=opts.cycle_us, boot_times=BootTimes.from_od(od)), od)
    run_mn(device, duration=opts.duration, status_file=opts.status_file, control=opts.control)


def bare_cn_dictionary(node_id: int) -> ObjectDictionary:
    """The dictionary of a bare CN `node_id` at its defaults: for a node of the cell (1, 2, 3)
    the appliance's process data (objects and default mapping) with no application, what a
    configuration tool (a CDC's DCF) finds on that node and the MN expects of it; for any other
    node the standard communication objects only. The CN swarm (epltools.swarm) builds its
    nodes with this too."""
    layout = None
    try:
        profile = node_profile(node_id)
        from eplcell.appliance_profiles import APPLIANCE_OF

        app = APPLIANCE_OF.get(profile.name)
        if app is not None and app != "mn_panel":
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
    return od


@cli.command("cn")
@cn_options
@click.option("--node-id", type=click.IntRange(1, 239), required=True)
def cn_cmd(**kwargs) -> None:
    opts = CnOptions.take(kwargs)
    opts.setup_process()
    od = bare_cn_dictionary(opts.node_id)
    opts.configure(od)
    cfg = CnConfig(opts.node_id, cycle_us=opts.cycle_us, identity=identity_from_od(od))
    run_cn(CnDevice(opts.cn_transport(), cfg, od), duration=opts.duration,
           status_file=opts.status_file)


if __name__ == "__main__":
    cli()
