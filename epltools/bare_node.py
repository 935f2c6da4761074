"""Bare POWERLINK nodes for segment tests and benchmarks: `python -m epltools.bare_node mn|cn`.

A bare node is the stack's MN or CN with the standard communication objects and no
application: what the segment tests, the transport and scale benchmarks and interoperability
runs need. The appliances start their nodes with the same runtime (epl.runtime.process) and
the same options (appliances.common.node_cli).
"""
from __future__ import annotations

import dataclasses

import click

from appliances.common.node_cli import CnOptions, MnOptions, cn_options, mn_options
from epl.device import CnDevice, MnDevice
from epl.dll.cn import CnConfig
from epl.boot import BootTimes
from epl.dll.mn import MnConfig
from epl.od import ObjectDictionary
from epl.profiles import node_profile
from epl.sdo.client import SdoClient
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
    n, cycle_ns = len(opts.cns), opts.cycle_us * 1000
    # 0x1F89/8 MNConfigurationTimeout: all CNs are configured at once through the one
    # asynchronous slot per cycle, so the last one's configuration ends after some tens of
    # cycles per CN (docs/BENCHMARKS.md, "Scale"); raised to that, never lowered
    od.set(0x1F89, 8, max(int(od.get(0x1F89, 8)), CONFIG_CYCLES_PER_CN * n * cycle_ns // 1000))
    device = MnDevice(opts.mn_transport(), cn_specs_from_od(od, opts.cns),
                      MnConfig(cycle_us=opts.cycle_us, boot_times=BootTimes.from_od(od)), od)
    scale_sdo_timeouts(device.sdo, n, cycle_ns)
    run_mn(device, duration=opts.duration, status_file=opts.status_file, control=opts.control)


#: cycles of the asynchronous slot one CN's configuration may take while all are configured
CONFIG_CYCLES_PER_CN = 32


def scale_sdo_timeouts(sdo: SdoClient, n_cns: int, cycle_ns: int) -> None:
    """The MN's SDO timeouts for `n_cns` CNs configured at once. All of them share the one
    asynchronous slot per cycle, the MN's frames alternating with the CNs' answers. The
    sequence layer times a frame from when it leaves (`SequenceLayer.left`), but the CN's answer
    leaves only when an SoA invites it, up to ~2N cycles later, against a 50 ms default per try;
    and a whole transfer waits in the queue behind one frame per other CN, ~2N cycles per step,
    against its own timeout. Raised to 4N cycles per try and 16N cycles per transfer; for the
    cell's 3 CNs the defaults stay (docs/BENCHMARKS.md, "Scale")."""
    cfg = sdo.seq_config
    sdo.seq_config = dataclasses.replace(cfg, timeout_ns=max(cfg.timeout_ns, 4 * n_cns * cycle_ns))
    sdo.transfer_timeout_ns = max(sdo.transfer_timeout_ns, 16 * n_cns * cycle_ns)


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
