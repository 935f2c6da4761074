"""`python -m appliances.cn_io`: the distributed I/O (X20CP1382), POWERLINK CN 3.

The stack's CN (epl.runtime.process.run_cn) with the process data of process_data.LAYOUT and the
application of node.py: the PLC program (ball paths as valve sequences), the safety chain
(E-stops -> relay -> STO wire + valve supply) and the outputs to the plant, on zenoh.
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
    """Run the I/O node: valves, light, ball paths, E-stops and the safety relay."""
    from appliances.cn_io.node import STO_WIRE_SCHEMA, IoNode, RecordPublisher
    from appliances.cn_io.process_data import LAYOUT
    from epl.device import CnDevice
    from epl.dll.cn import CnConfig
    from epl.runtime.status import StatusWriter
    from epl.runtime.process import identity_from_od, run_cn, setup_process
    from appliances.common.node_cli import node_transport

    nodes = parse_members(members)
    setup_process(log_level, rt, cpu)
    od = cn_dictionary(LAYOUT, cycle_us, loss_threshold)
    session = bus.open_session(listen=zenoh_listen or None, connect=zenoh_connect)
    wire = RecordPublisher(session, STO_WIRE_SCHEMA, "<qBBB", express=True)
    outs = RecordPublisher(session, bus.SCHEMAS[bus.Key.OUTPUTS], "<qBB", express=True)
    t = node_transport(kind, LAYOUT.node_id, iface, nodes, udp_base)
    cfg = CnConfig(LAYOUT.node_id, cycle_us=cycle_us, identity=identity_from_od(od))
    device = CnDevice(t, cfg, od)
    node = IoNode(device.cn, device, od,
                  wire=lambda t, closed, state, inputs: wire.put(t, closed, state, inputs,
                                                               t_data_ns=t),
                  publish_outputs=lambda t, valves, light: outs.put(t, valves, light,
                                                                   t_data_ns=t))
    device.attach(node.app_hooks())
    sub = bus.BusSubscriber(session, bus.Key.BUTTONS, node.chain.on_buttons_message)
    node.chain.start()
    status = StatusWriter(app_status_path(status_file), node.snapshot)
    status.start()
    try:
        run_cn(device, duration=duration, status_file=status_file)
    finally:
        status.stop()
        node.chain.stop()
        sub.close()
        wire.close()
        outs.close()
        session.close()


if __name__ == "__main__":
    main(prog_name="python -m appliances.cn_io")
    sys.exit(0)
