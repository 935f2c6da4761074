"""`python -m appliances.cn_io`: the distributed I/O (X20CP1382), POWERLINK CN 3.

The process data of process_data.py and the application of node.py: the PLC program (ball
paths as valve sequences), the safety chain (E-stops -> relay -> STO wire + valve supply) and
the outputs to the plant, on zenoh. Started as every CN appliance is
(appliances.common.cn_appliance).
"""
from __future__ import annotations

from appliances.cn_io import process_data
from appliances.cn_io.node import IoNode
from appliances.common.cn_appliance import CnAppliance

APPLIANCE = CnAppliance(
    name="cn_io",
    summary="Run the I/O node: valves, light, ball paths, E-stops and the safety relay.",
    layout=process_data.LAYOUT, dictionary=process_data.object_dictionary,
    make_app=IoNode.on_bus)

if __name__ == "__main__":
    APPLIANCE.main()
