"""A CN's dictionary, built one way for every user (the CN itself, the panel's view of its
peers, `eplcell xdd` / `eplcell sdo`): the node's communication profile (epl.profiles) extended
by the application objects its process-data layout declares, the default mapping written.
Each CN's ``process_data.py`` offers ``profile()`` and ``object_dictionary()`` through these.
"""
from __future__ import annotations

from epl.od import ObjectDictionary
from epl.pdo_layout import CnPdoLayout
from epl.profiles import NodeProfile, node_profile


def cn_profile(layout: CnPdoLayout) -> NodeProfile:
    """The CN's whole profile: communication objects + process data + other application
    objects (the layout's ``extra``, e.g. parameters)."""
    return layout.cn_profile(node_profile(layout.node_id))


def cn_object_dictionary(layout: CnPdoLayout) -> ObjectDictionary:
    """A fresh dictionary of the CN with its default PDO mapping written (what it boots with)."""
    od = cn_profile(layout).object_dictionary()
    layout.configure_cn(od)
    return od
