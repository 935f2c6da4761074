"""`python -m appliances.cn_camera`: the event camera, POWERLINK CN 1 (docs/DESIGN.md, "Hosts
and links", "Data flow").

Subscribes the plant's events on zenoh (``cell/plant/events``), filters them with LDSI, tracks
the ball and sends position, stamp and counters in its PRes (process_data.py); the MN steers it
through the PReq (enable, reset) and sets the LDSI and tracker parameters by SDO (params.py).
Its ``<name>.app.json`` holds the filter counters and the per-batch cost. Started as every CN
appliance is (appliances.common.cn_appliance); the numba kernels are compiled (or loaded from
the cache) before the first cycle, not in it.
"""
from __future__ import annotations

from appliances.cn_camera import process_data
from appliances.cn_camera.node import CameraNode, warm_up
from appliances.common.cn_appliance import CnAppliance

APPLIANCE = CnAppliance(
    name="cn_camera",
    summary="Run the event camera CN: zenoh events -> LDSI -> tracker -> PRes.",
    layout=process_data.LAYOUT, dictionary=process_data.object_dictionary,
    make_app=CameraNode.on_bus, prepare=warm_up, node_id_option=True)

if __name__ == "__main__":
    APPLIANCE.main()
