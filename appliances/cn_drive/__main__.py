"""`python -m appliances.cn_drive`: the 2-axis servo drive (ACOPOS micro), POWERLINK CN 2.

The stack's CN (epl.runtime.process.run_cn) with the process data of process_data.LAYOUT and the
application of node.py: the CiA 402 Drive model stepped every cycle, the STO wire from the
safety relay (cn_io) and the arm angles to the plant, on zenoh.
"""
from __future__ import annotations

import sys

import click

from appliances.common import bus
from appliances.common.cn_cli import (app_status_path, cn_app_options, cn_dictionary,
                                       parse_members)


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@cn_app_options
def main(kind, iface, udp_base, cycle_us, duration, status_file, rt, cpu, log_level, members,
         loss_threshold, zenoh_connect, zenoh_listen) -> None:
    """Run the drive node: two CiA 402 axes, STO input, angles to the plant."""
    from appliances.cn_drive.node import DriveNode, StoWire
    from appliances.cn_drive.process_data import LAYOUT
    from appliances.cn_io.node import STO_WIRE_KEY, RecordPublisher
    from epl.device import CnDevice
    from epl.dll.cn import CnConfig
    from epl.runtime.status import StatusWriter
    from epl.runtime.process import identity_from_od, run_cn, setup_process
    from appliances.common.node_cli import node_transport

    nodes = parse_members(members)
    setup_process(log_level, rt, cpu)
    od = cn_dictionary(LAYOUT, cycle_us, loss_threshold)
    session = bus.open_session(listen=zenoh_listen or None, connect=zenoh_connect)
    angles = RecordPublisher(session, bus.SCHEMAS[bus.Key.ANGLES], "<qdd")
    wire = StoWire()
    wire_sub = session.declare_subscriber(STO_WIRE_KEY, wire.on_sample)
    t = node_transport(kind, LAYOUT.node_id, iface, nodes, udp_base)
    cfg = CnConfig(LAYOUT.node_id, cycle_us=cycle_us, identity=identity_from_od(od))
    device = CnDevice(t, cfg, od)
    node = DriveNode(device.cn, device, od, wire=wire,
                     publish_angles=lambda t, m1, m2, stamp: angles.put(t, m1, m2,
                                                                      t_data_ns=stamp))
    device.attach(node.app_hooks())
    status = StatusWriter(app_status_path(status_file), node.snapshot)
    status.start()
    try:
        run_cn(device, duration=duration, status_file=status_file)
    finally:
        status.stop()
        wire_sub.undeclare()
        angles.close()
        session.close()


if __name__ == "__main__":
    main(prog_name="python -m appliances.cn_drive")
    sys.exit(0)
