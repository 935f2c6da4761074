"""POWERLINK transports: move frame bytes between nodes over raw Ethernet, UDP or memory.

``open_transport("raw", ifname="epl0", node_id=1)``, ``open_transport("udp", node_id=1)`` or
``MemoryHub().attach(1)``; all share :class:`Transport` (``send``, ``recv``, ``fileno``,
``counters``, ``close``). See ``base`` for the interface and each backend for its addressing.
"""
from epl.transport.base import (ALL_GROUPS, MAX_FRAME, MIN_FRAME, Destination, Group,
    Received, Transport, TransportCounters, open_transport, register_transport,
    transport_names)

__all__ = [
    "ALL_GROUPS",
    "MAX_FRAME",
    "MIN_FRAME",
    "Destination",
    "Group",
    "Received",
    "Transport",
    "TransportCounters",
    "open_transport",
    "register_transport",
    "transport_names",
]
