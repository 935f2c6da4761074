"""Each node's whole dictionary, application objects included, for the CLI tools.

`epl.profiles` knows the communication objects; the appliances add theirs (0x2000+): a CN in
its ``process_data.LAYOUT`` (appliances.common.cn_dictionary, the one way a CN's dictionary is
built, as its ``object_dictionary()``), the panel in its mirror of the CNs and its own objects. `eplcell sdo` (to know a
value's type) and `eplcell xdd` (to describe the device a configuration tool will meet) want
the whole thing, built here from the same declarations the appliances run on.
"""
from __future__ import annotations

import importlib

from epl.profiles import NodeProfile, node_profile

#: node name (as epl.profiles) -> appliance package
APPLIANCE_OF = {"camera": "cn_camera", "drive": "cn_drive", "io": "cn_io", "mn": "mn_panel"}


def appliance_profile(node: str | int) -> NodeProfile:
    """The node's profile with its appliance's application objects."""
    base = node_profile(node)
    app = APPLIANCE_OF.get(base.name)
    if app == "mn_panel":
        from appliances.mn_panel.app import PanelConfig
        from appliances.mn_panel.objects import panel_entries
        from appliances.mn_panel.peers import load_peers, mirror_entries

        cfg = PanelConfig()
        return base.extended(mirror_entries(load_peers()) + panel_entries(cfg.geometry))
    if app is not None:
        from appliances.common.cn_dictionary import cn_profile

        return cn_profile(importlib.import_module(f"appliances.{app}.process_data").LAYOUT)
    return base
