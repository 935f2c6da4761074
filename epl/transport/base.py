"""The one narrow interface every POWERLINK transport offers (docs/DESIGN.md, "Layers").

A transport moves the bytes of one POWERLINK frame, starting at its MessageType octet (what follows
the Ethernet header, or what a POWERLINK/UDP datagram carries). It knows nothing of the codec.

As in python-can, the public :meth:`Transport.recv` does the timeout (one ``select`` on the
transport's file descriptor) and each backend implements a single internal method,
``_recv_nowait``, that returns the next *valid* frame already queued, or ``None``. Malformed input is
counted in :class:`TransportCounters` and dropped inside the backend, never raised.

Backends register by name (``"raw"``, ``"udp"``, ``"memory"``) and are opened with
:func:`open_transport`; their modules are imported only when first opened.
"""
from __future__ import annotations

import dataclasses
import enum
import importlib
import select
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Union

from epl.clock import mono_ns
from epl.constants import MAC_ASND, MAC_BROADCAST, MAC_PRES, MAC_SOA, MAC_SOC, NodeId

#: a POWERLINK frame shorter than its basic header (MessageType, Destination, Source) is malformed
MIN_FRAME = 3
#: largest frame a transport carries: one Ethernet payload (the POWERLINK MTU, DS 301 §4.6.1.1)
MAX_FRAME = 1500


class Group(enum.Enum):
    """The multicast destinations of DS 301 §4.6.1.1 (C_DLL_MULTICAST_*) and broadcast.

    The value is the destination MAC on Ethernet; other transports only use the name.
    """

    SOC = MAC_SOC
    PRES = MAC_PRES
    SOA = MAC_SOA
    ASND = MAC_ASND
    BROADCAST = MAC_BROADCAST


#: the four POWERLINK multicast groups a node joins by default (broadcast needs no joining)
ALL_GROUPS: tuple[Group, ...] = (Group.SOC, Group.PRES, Group.SOA, Group.ASND)

#: where a frame goes: a node ID (1..254 unicast, 255 = broadcast) or a multicast group
Destination = Union[int, Group]


def check_node_id(node_id: int) -> int:
    """Return `node_id` if it names one node (1..254: CNs, the MN 240, diagnostic, router)."""
    if not isinstance(node_id, int) or not NodeId.INVALID < node_id < NodeId.BROADCAST:
        raise ValueError(f"node ID must be 1..254, got {node_id!r}")
    return int(node_id)


def normalise_destination(dst: Destination) -> Destination:
    """Map node 255 to ``Group.BROADCAST`` and reject what is neither a node nor a group."""
    if isinstance(dst, Group):
        return dst
    if dst == NodeId.BROADCAST:
        return Group.BROADCAST
    return check_node_id(dst)


@dataclass(frozen=True, slots=True)
class Received:
    """One received frame.

    ``frame`` is a memoryview into the transport's reusable receive buffer: it is valid only until
    the next ``recv`` on the same transport (zero copy). Keep it with :meth:`tobytes` or
    :meth:`detach`. Raw Ethernet frames keep the padding to the 60-octet minimum (up to 46 octets
    of POWERLINK data); the codec must rely on its own length fields, as DS 301 frames do.
    """

    frame: memoryview
    #: kernel receive timestamp (SO_TIMESTAMPNS), CLOCK_REALTIME ns, comparable with epl.clock.now_ns
    t_ns: int
    #: the sender's address: its MAC (raw), its (host, port) (udp) or its node ID (memory)
    src_addr: bytes | tuple[str, int] | int
    #: the sender's node ID when the transport knows it from the address, else None
    src_node: int | None

    def tobytes(self) -> bytes:
        """A copy of the frame that outlives the receive buffer."""
        return self.frame.tobytes()

    def detach(self) -> Received:
        """The same record with a private copy of the frame."""
        return dataclasses.replace(self, frame=memoryview(self.frame.tobytes()))


@dataclass(slots=True)
class TransportCounters:
    """What a transport moved and what it dropped; observable by anyone."""

    sent_frames: int = 0
    sent_bytes: int = 0
    recv_frames: int = 0
    recv_bytes: int = 0
    #: shorter than the 3-octet basic header
    dropped_short: int = 0
    #: Ethernet frame whose EtherType is not 0x88AB (raw only)
    dropped_ethertype: int = 0
    #: larger than the receive buffer (truncated by the kernel)
    dropped_oversize: int = 0
    #: unicast for another MAC or a multicast group not joined: what a real NIC filter drops
    dropped_not_ours: int = 0
    #: sends the kernel refused for lack of buffer space (EAGAIN / ENOBUFS): a lost frame
    dropped_send: int = 0
    #: our own frames sent back to us (a bridge port in hairpin mode; raw only)
    dropped_own: int = 0
    #: receive or send errors because the node's own link was down (raw only)
    link_down_events: int = 0

    def snapshot(self) -> TransportCounters:
        """A copy that no longer changes."""
        return dataclasses.replace(self)


class Pollable(ABC):
    """A file descriptor with a queue of records behind it and a timed ``recv``.

    Subclasses implement ``fileno`` and ``_recv_nowait``; ``recv`` polls the descriptor between
    tries. ``wake_fds``: more descriptors that end a ``recv`` early (returning None) when they
    become readable, e.g. an application's eventfd that says "data to work on": the node's
    thread then does that work at once instead of at its next frame.
    """

    wake_fds: tuple[int, ...] = ()

    @abstractmethod
    def fileno(self) -> int:
        """The descriptor an event loop waits on (readable when a frame may be queued)."""

    @abstractmethod
    def _recv_nowait(self) -> Any | None:
        """The next valid record already queued, or None; drops and counts malformed input."""

    def recv(self, timeout: float | None = None) -> Any | None:
        """The next valid frame, waiting at most `timeout` seconds (None: forever; 0: no wait).

        The wait is a ``select`` with a microsecond timeout: the cycle's PRes timeout is a few
        hundred µs, which ``poll``'s whole milliseconds would stretch to a full cycle.
        """
        item = self._recv_nowait()
        if item is not None or timeout == 0:
            return item
        fd = self.fileno()
        deadline = None if timeout is None else mono_ns() + int(timeout * 1e9)
        while True:
            if deadline is None:
                wait = None
            else:
                left = deadline - mono_ns()
                if left <= 0:
                    # a backend may queue frames that do not wake the select (a deferred
                    # socket): they count as received by now
                    return self._recv_nowait()
                wait = left / 1e9
            ready = select.select((fd, *self.wake_fds), (), (), wait)[0]
            if ready:
                item = self._recv_nowait()
                if item is not None:
                    return item
                if ready[-1] != fd:  # woken by the application
                    return None


class TxFrame:
    """A frame its owner keeps and patches in place, then sends again and again: the cycle's
    PReq, PRes, SoC and SoA are built once and only their changing octets are written each
    cycle (no allocation on the hot path).

    ``pl`` is the POWERLINK part (MessageType octet first, ``capacity`` octets, writable);
    ``length`` of them are sent. The transport's own framing (an Ethernet header, padding to
    the wire's minimum) lives around it; only the transport that made the frame sends it
    (:meth:`Transport.tx_frame`, :meth:`Transport.send_tx`).
    """

    __slots__ = ("dst", "pl", "length", "wire", "_buf", "_head", "_min")

    def __init__(self, dst: Destination, capacity: int, *, head: bytes = b"",
                 min_wire: int = 0) -> None:
        self.dst = dst
        self._head = len(head)
        self._min = min_wire
        self._buf = bytearray(max(self._head + capacity, min_wire))
        self._buf[:self._head] = head
        self.pl = memoryview(self._buf)[self._head:self._head + capacity]
        self.length = 0
        self.wire = memoryview(self._buf)
        self.set_length(capacity)

    def set_length(self, n: int) -> None:
        """Send the first `n` POWERLINK octets (padding beyond them is zero)."""
        if not MIN_FRAME <= n <= len(self.pl):
            raise ValueError(f"frame of {n} octets: this buffer holds {MIN_FRAME}..{len(self.pl)}")
        end = self._head + n
        if n < self.length:
            self._buf[end:self._head + self.length] = bytes(self.length - n)
        self.length = n
        self.wire = memoryview(self._buf)[:max(end, self._min)]

    def set_head(self, head: bytes) -> None:
        """New transport framing (e.g. the destination's MAC was learned anew)."""
        self._buf[:self._head] = head


class Transport(Pollable):
    """Sends and receives POWERLINK frames for one node.

    Backends implement ``_send(frame, dst)`` (``dst`` already normalised), ``_recv_nowait()``,
    ``fileno()`` and ``_close()``. The base checks sizes and keeps the send counters.

    The cycle engines use the allocation-free pair instead of ``send``/``recv``:
    :meth:`tx_frame` + :meth:`send_tx` for their prebuilt frames, :meth:`next_frame` +
    :meth:`wait` to receive (the stamp of the frame is :attr:`rx_t_ns`). Backends may override
    them with a faster path (raw Ethernet reads a kernel ring, see epl.transport.raw).
    """

    #: kernel receive stamp (CLOCK_REALTIME ns) of the frame the last next_frame() returned
    rx_t_ns: int = 0

    #: registry name of the backend
    name: ClassVar[str] = ""

    def __init__(self, node_id: int) -> None:
        self.node_id = check_node_id(node_id)
        self.counters = TransportCounters()
        self._closed = False

    # -- sending -----------------------------------------------------------------------------
    def send(self, frame: bytes | bytearray | memoryview, dst: Destination) -> None:
        """Send one frame (MessageType octet first) to a node or a multicast group.

        A frame the kernel cannot queue is counted in ``dropped_send``, not raised: on a real
        segment it would be lost too. A frame of the wrong size is a programming error.
        """
        n = len(frame)
        if not MIN_FRAME <= n <= MAX_FRAME:
            raise ValueError(f"frame of {n} octets: POWERLINK frames are {MIN_FRAME}..{MAX_FRAME}")
        if self._closed:
            raise ValueError(f"{self.name} transport of node {self.node_id} is closed")
        if self._send(frame, normalise_destination(dst)):
            c = self.counters
            c.sent_frames += 1
            c.sent_bytes += n
        else:
            self.counters.dropped_send += 1

    @abstractmethod
    def _send(self, frame: bytes | bytearray | memoryview, dst: Destination) -> bool:
        """Put the frame on the wire; False if the kernel had no room for it."""

    # -- the engines' path: prebuilt frames, no records ---------------------------------------
    def tx_frame(self, dst: Destination, capacity: int) -> TxFrame:
        """A frame buffer of `capacity` POWERLINK octets to `dst`, kept and reused by its owner."""
        if not MIN_FRAME <= capacity <= MAX_FRAME:
            raise ValueError(f"frame of {capacity} octets: POWERLINK frames are "
                             f"{MIN_FRAME}..{MAX_FRAME}")
        return TxFrame(normalise_destination(dst), capacity)

    def send_tx(self, tx: TxFrame) -> None:
        """Send a frame made by :meth:`tx_frame` (its first ``tx.length`` octets)."""
        self.send(tx.pl[:tx.length], tx.dst)

    def next_frame(self) -> memoryview | None:
        """The next valid frame already queued, or None, without waiting; its stamp is
        :attr:`rx_t_ns`. The view is valid until the next receive on this transport."""
        rx = self._recv_nowait()
        if rx is None:
            return None
        self.rx_t_ns = rx.t_ns
        return rx.frame

    def wait(self, timeout: float, wake: bool = True) -> None:
        """Wait up to `timeout` s for a frame (or, with `wake`, a wake descriptor); then call
        next_frame."""
        select.select((self.fileno(), *self.wake_fds) if wake else (self.fileno(),), (), (),
                      timeout)

    # -- receiving: Pollable.recv, typed --------------------------------------------------------
    def recv(self, timeout: float | None = None) -> Received | None:
        """The next valid frame, or None after `timeout` seconds (None: wait forever)."""
        if self._closed:
            raise ValueError(f"{self.name} transport of node {self.node_id} is closed")
        return super().recv(timeout)

    # -- life cycle -----------------------------------------------------------------------------
    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Release the socket; safe to call twice."""
        if not self._closed:
            self._closed = True
            self._close()

    @abstractmethod
    def _close(self) -> None:
        """Release the backend's resources."""

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<{type(self).__name__} node={self.node_id}{' closed' if self._closed else ''}>"


# -- registry -----------------------------------------------------------------------------------
#: backend name -> "module:Class", imported on first use
_BACKENDS: dict[str, str | Callable[..., Transport]] = {
    "raw": "epl.transport.raw:RawTransport",
    "udp": "epl.transport.udp:UdpTransport",
    "memory": "epl.transport.memory:MemoryTransport",
}


def register_transport(name: str, factory: str | Callable[..., Transport]) -> None:
    """Add a backend: a factory, or a "module:attribute" string imported when first opened."""
    _BACKENDS[name] = factory


def transport_names() -> list[str]:
    return sorted(_BACKENDS)


def open_transport(name: str, **kwargs: Any) -> Transport:
    """Open the backend registered as `name` with its keyword arguments (see each backend)."""
    try:
        factory = _BACKENDS[name]
    except KeyError:
        raise ValueError(
            f"unknown transport {name!r}; choose one of {', '.join(transport_names())}"
        ) from None
    if isinstance(factory, str):
        module, _, attr = factory.partition(":")
        factory = getattr(importlib.import_module(module), attr)
        _BACKENDS[name] = factory
    return factory(**kwargs)
