"""The panel's view of its three CNs: their process data layouts, mirrored in the MN's OD.

Each CN appliance declares its process data once (``appliances/<cn>/process_data.py``: ``LAYOUT``,
``MN_BASE`` and ``object_dictionary()``; docs/DESIGN.md, "Process data"); the panel mirrors it
with ``LAYOUT.mn_entries(MN_BASE)`` and maps channel ``position in the CN list`` with
``configure_mn``. That module is all the panel knows of a CN appliance. The control loop needs a handful of
those values (the camera's ball position, the drive's controlwords ...): :data:`ROLES` names
them, and :meth:`Peer.key` finds each by NAME (never by position), so a layout may reorder
or add objects freely; a renamed object fails at start-up with the names the layout has.
"""
from __future__ import annotations

import importlib
import logging
from dataclasses import dataclass, field
from functools import cached_property
from types import MappingProxyType
from typing import Callable, Mapping

from epl.constants import NODE_CAMERA, NODE_DRIVE, NODE_IO
from epl.od import Entry, ObjectDictionary
from epl.pdo_layout import CnPdoLayout, PdoVar

log = logging.getLogger("mn_panel.peers")

#: the panel's CNs in the MN's CN list order (channel = position): appliance name, node ID
CNS: tuple[tuple[str, int], ...] = (("cn_camera", NODE_CAMERA), ("cn_drive", NODE_DRIVE),
                                    ("cn_io", NODE_IO))

#: role -> accepted object names, per CN. The first name a layout declares wins.
ROLES: Mapping[str, Mapping[str, tuple[str, ...]]] = MappingProxyType({
    "cn_camera": {
        "x": ("BallX_I32",), "y": ("BallY_I32",), "stamp": ("BallStamp_U64",),
        "valid": ("BallValid_U8",),
    },
    "cn_drive": {
        "cw1": ("ControlWord1_U16",), "cw2": ("ControlWord2_U16",),
        "mode1": ("ModesOfOperation1_I8",), "mode2": ("ModesOfOperation2_I8",),
        "target1": ("TargetPosition1_I32",), "target2": ("TargetPosition2_I32",),
        "stamp": ("SensorStamp_U64",),
        "sw1": ("StatusWord1_U16",), "sw2": ("StatusWord2_U16",),
        "display1": ("ModesDisplay1_I8",), "display2": ("ModesDisplay2_I8",),
        "pos1": ("PositionActual1_I32",), "pos2": ("PositionActual2_I32",),
    },
    "cn_io": {
        "path": ("PathSelect_U8",), "speed": ("PathSpeed_U8",),
        "light": ("WriteOutput8Bit2_U8",),  # bit 0 = table light
        "reset_ack": ("HmiControl_U8",),  # bit 0 = safety reset acknowledge (0 -> 1 edge)
        "inputs": ("ReadInput8Bit1_U8",),
        "safety": ("RelayState_U8",),
    },
})
#: roles a layout may lack (the panel then does without)
OPTIONAL_ROLES = frozenset({("cn_camera", "valid"), ("cn_drive", "display1"),
                            ("cn_drive", "display2"), ("cn_drive", "mode1"),
                            ("cn_drive", "mode2"), ("cn_io", "reset_ack"),
                            ("cn_io", "safety"), ("cn_io", "light")})


@dataclass(frozen=True)
class Peer:
    """One CN as the MN mirrors it."""

    name: str
    node_id: int
    channel: int
    layout: CnPdoLayout
    mn_base: int
    #: a fresh dictionary of the CN itself (its ``process_data.object_dictionary``)
    dictionary: Callable[[], ObjectDictionary]
    attrs: Mapping[str, object] = field(default_factory=dict)  # other module constants

    def var(self, names: tuple[str, ...]) -> PdoVar:
        by_name = {v.name: v for v in self.layout.rpdo + self.layout.tpdo}
        for n in names:
            if n in by_name:
                return by_name[n]
        raise KeyError(f"{self.name}: none of {list(names)} in its layout "
                       f"(it has {sorted(by_name)})")

    def mirror_key(self, name: str) -> tuple[int, int] | None:
        """(index, sub) of the mirror of the mapped object ``name``; None if the layout lacks it."""
        try:
            return self.layout.mn_key(self.mn_base, self.var((name,)))
        except KeyError:
            return None

    def cn_key(self, name: str) -> tuple[int, int]:
        """(index, sub) of the object ``name`` in the CN's own dictionary (an SDO target, e.g. a
        parameter); SdoAbortError if it has none."""
        return self._cn_od.key(name)

    @cached_property
    def _cn_od(self) -> ObjectDictionary:
        return self.dictionary()

    def key(self, role: str) -> tuple[int, int] | None:
        """(index, sub) of a role's mirror in the MN's OD; None for a missing optional role."""
        try:
            return self.layout.mn_key(self.mn_base, self.var(ROLES[self.name][role]))
        except KeyError:
            if (self.name, role) in OPTIONAL_ROLES:
                return None
            raise


def load_peer(name: str, node_id: int, channel: int) -> Peer:
    """The CN's declared layout (``appliances/<name>/process_data.py``)."""
    mod = importlib.import_module(f"appliances.{name}.process_data")
    attrs = {k: getattr(mod, k) for k in dir(mod) if k.isupper()}
    layout: CnPdoLayout = mod.LAYOUT
    if layout.node_id != node_id:
        raise ValueError(f"{name}: LAYOUT is for node {layout.node_id}, the panel expects {node_id}")
    return Peer(name, node_id, channel, layout, int(mod.MN_BASE), mod.object_dictionary, attrs)


def load_peers(nodes: tuple[int, ...] = tuple(n for _, n in CNS)) -> dict[str, Peer]:
    """The peers among ``nodes`` (the --cns list), each on its channel = position in the list."""
    known = {n: name for name, n in CNS}
    peers = {}
    for ch, n in enumerate(nodes):
        if n in known:
            peers[known[n]] = load_peer(known[n], n, ch)
    return peers


def mirror_entries(peers: Mapping[str, Peer]) -> list[Entry]:
    out: list[Entry] = []
    for p in peers.values():
        out += p.layout.mn_entries(p.mn_base)
    return out


def configure_mirrors(od: ObjectDictionary, peers: Mapping[str, Peer]) -> None:
    """Map each peer's channel, and point the channel's NodeID_U8 at it (the MN profile lists
    the cell's CNs 1, 2, 3 in order; a shorter --cns list moves them to lower channels)."""
    for p in peers.values():
        od.update(0x1400 + p.channel, 1, p.node_id)
        od.update(0x1800 + p.channel, 1, p.node_id)
        p.layout.configure_mn(od, p.channel, p.mn_base)
