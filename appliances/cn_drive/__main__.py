"""`python -m appliances.cn_drive`: the 2-axis servo drive (ACOPOS micro), POWERLINK CN 2.

The process data of process_data.py and the application of node.py: the CiA 402 Drive model
stepped every cycle, the STO wire from the safety relay (cn_io) and the arm angles to the plant,
on zenoh. Started as every CN appliance is (appliances.common.cn_appliance).
"""
from __future__ import annotations

from appliances.cn_drive import process_data
from appliances.cn_drive.node import DriveNode
from appliances.common.cn_appliance import CnAppliance

APPLIANCE = CnAppliance(
    name="cn_drive",
    summary="Run the drive node: two CiA 402 axes, STO input, angles to the plant.",
    layout=process_data.LAYOUT, dictionary=process_data.object_dictionary,
    make_app=DriveNode.on_bus)

if __name__ == "__main__":
    APPLIANCE.main()
