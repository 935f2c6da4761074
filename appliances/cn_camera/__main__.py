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

import click

from appliances.cn_camera import process_data
from appliances.cn_camera.node import CameraNode, warm_up
from appliances.common.cn_appliance import CnAppliance


def power_up(od, values: dict) -> None:
    """--tracker-mode: Tracker_Mode_U8 (0x2027) at power-up (None: the dictionary's)."""
    mode = values.get("tracker_mode")
    if mode is not None:
        from appliances.cn_camera.params import TRACKER_INDEX

        od.set(TRACKER_INDEX["mode"], 0, 1 if mode == "fresh" else 0)


APPLIANCE = CnAppliance(
    name="cn_camera",
    summary="Run the event camera CN: zenoh events -> LDSI -> tracker -> PRes.",
    layout=process_data.LAYOUT, dictionary=process_data.object_dictionary,
    make_app=CameraNode.on_bus, prepare=warm_up, node_id_option=True,
    own_options=(click.option("--tracker-mode", type=click.Choice(["fresh", "paper"]),
                              default=None, help="Tracker_Mode_U8 (0x2027) at power-up "
                              "[default: the dictionary's]"),),
    power_up=power_up)


if __name__ == "__main__":
    APPLIANCE.main()
