"""POWERLINK frames as UDP datagrams on loopback, for users without root.

Scheme: node N listens on ``127.0.1.N`` port 3819 (UDP_PORT_EPL; node 240 = 127.0.1.240), and a
datagram carries exactly the bytes a raw Ethernet frame carries after its header, padded to
46 octets as on Ethernet (tshark flags shorter SoA and NMTCommand frames as malformed).
Linux routes all of 127/8 to ``lo`` with no set-up, every node sends from its own address (so the
source address names the sender), and a capture ``tshark -i lo -f 'udp port 3819'`` decodes as
POWERLINK because Wireshark binds its ``epl`` dissector to UDP port 3819. The base (``127.0.1.0``)
can be moved, e.g. to keep parallel test runs apart; a clash is a clear EADDRINUSE on open.

Multicast groups (SoC, PRes, SoA, ASnd, broadcast) are emulated by sending one datagram to every
member of the topology (``members``, default the cell's nodes 240, 1, 2, 3) except the sender.
Real IP multicast on ``lo`` works on this kernel but was not chosen: it needs a second socket per
node (a socket bound to 127.0.1.N cannot receive a group datagram, so ``fileno`` would stop being
one descriptor), IP_MULTICAST_LOOP hands each node its own frames back, and two cells on one host
joined to the same group would hear each other silently, where the unicast scheme fails loudly.
The price is one ``sendto`` per member: a few µs per extra member (see ``eplcell bench
transport``), and a capture shows a multicast frame once per receiver.
"""
from __future__ import annotations

import errno
import ipaddress
import select
import socket
from collections.abc import Iterable, Mapping

from epl.constants import NODE_CAMERA, NODE_DRIVE, NODE_IO, NODE_MN, UDP_PORT_EPL
from epl.transport.base import (ALL_GROUPS, MAX_FRAME, MIN_FRAME, Destination, Group,
    Received, Transport, TxFrame, check_node_id)
from epl.transport.raw import (
    ANC_SIZE,
    DEFAULT_RCVBUF,
    SO_RCVBUFFORCE,
    SO_TIMESTAMPNS,
    kernel_stamp_ns,
)

#: POWERLINK/UDP datagrams are padded to the Ethernet minimum payload, like raw frames
MIN_EPL_DATAGRAM = 46
#: default loopback base: node N is base + N
DEFAULT_BASE = "127.0.1.0"
#: the cell's POWERLINK nodes (docs/DESIGN.md, "Hosts and links")
CELL_NODES: tuple[int, ...] = (NODE_MN, NODE_CAMERA, NODE_DRIVE, NODE_IO)


def node_address(node_id: int, base: str = DEFAULT_BASE, port: int = UDP_PORT_EPL) -> tuple[str, int]:
    """The (host, port) node `node_id` listens on."""
    net = ipaddress.IPv4Address(base)
    if not net.is_loopback or int(net) & 0xFF:
        raise ValueError(f"UDP base must be a 127.x.y.0 address, got {base!r}")
    return str(net + check_node_id(node_id)), port


class UdpTransport(Transport):
    """One node's POWERLINK port as a UDP socket on loopback.

    ``members``: the nodes a multicast frame reaches, one list for every group or a mapping
    group -> nodes. Datagrams from addresses outside the scheme are delivered with
    ``src_node=None`` (a test tool, a router).
    """

    name = "udp"

    def __init__(
        self,
        node_id: int,
        *,
        members: Iterable[int] | Mapping[Group, Iterable[int]] = CELL_NODES,
        base: str = DEFAULT_BASE,
        port: int = UDP_PORT_EPL,
        rcvbuf: int = DEFAULT_RCVBUF,
    ) -> None:
        super().__init__(node_id)
        self.address = node_address(self.node_id, base, port)
        groups = (*ALL_GROUPS, Group.BROADCAST)
        if isinstance(members, Mapping):
            per_group = {g: tuple(members.get(g, ())) for g in groups}
        else:
            nodes = tuple(members)
            per_group = {g: nodes for g in groups}
        self._addr_of = {n: node_address(n, base, port) for n in range(1, 255)}
        self._node_of = {a: n for n, a in self._addr_of.items()}
        self._fanout: dict[Destination, tuple[tuple[str, int], ...]] = {
            g: tuple(self._addr_of[check_node_id(n)] for n in dict.fromkeys(ns) if n != self.node_id)
            for g, ns in per_group.items()
        }
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            try:
                self._sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, rcvbuf)
            except PermissionError:
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            self._sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            self._sock.bind(self.address)
            self._sock.setblocking(False)
        except BaseException:
            self._sock.close()
            raise
        self._fd = self._sock.fileno()
        self._ready = False
        self._buf = bytearray(MAX_FRAME + 4)  # +4: room to detect oversize datagrams
        self._view = memoryview(self._buf)
        self._bufs = [self._view]

    def fileno(self) -> int:
        return self._sock.fileno()

    # -- the engines' path: no exceptions on an empty socket -----------------------------------
    def wait(self, timeout: float, wake: bool = True) -> None:
        fds = (self._fd, *self.wake_fds) if wake else (self._fd,)
        self._ready = self._fd in select.select(fds, (), (), timeout)[0]

    def next_frame(self) -> memoryview | None:
        """A datagram, if the last :meth:`wait` saw one queued: each read follows a select
        that said so, so an empty socket never costs a failed recvmsg (an exception in
        Python). More datagrams queued behind it are found by the next wait at once."""
        if not self._ready:
            return None
        self._ready = False
        rx = self._recv_nowait()
        if rx is None:
            return None
        self.rx_t_ns = rx.t_ns
        return rx.frame

    def tx_frame(self, dst: Destination, capacity: int) -> TxFrame:
        tx = super().tx_frame(dst, capacity)
        return TxFrame(tx.dst, capacity, min_wire=MIN_EPL_DATAGRAM)

    def send_tx(self, tx: TxFrame) -> None:
        if self._closed:
            raise ValueError(f"udp transport of node {self.node_id} is closed")
        dst = tx.dst
        targets = self._fanout[dst] if isinstance(dst, Group) else (self._addr_of[dst],)
        if self._sendto(tx.wire, targets):
            c = self.counters
            c.sent_frames += 1
            c.sent_bytes += tx.length
        else:
            self.counters.dropped_send += 1

    def _send(self, frame: bytes | bytearray | memoryview, dst: Destination) -> bool:
        targets = self._fanout[dst] if isinstance(dst, Group) else (self._addr_of[dst],)
        if len(frame) < MIN_EPL_DATAGRAM:
            # padded as on Ethernet: Wireshark reads SoA and NMTCommand up to 46 octets and
            # marks shorter POWERLINK/UDP frames malformed
            frame = bytes(frame).ljust(MIN_EPL_DATAGRAM, b"\0")
        return self._sendto(frame, targets)

    def _sendto(self, frame, targets) -> bool:
        sendto, ok = self._sock.sendto, True
        for target in targets:
            try:
                sendto(frame, target)
            except (BlockingIOError, InterruptedError):
                ok = False
            except OSError as exc:  # ENOBUFS: lost; ECONNREFUSED: an earlier datagram had no taker
                if exc.errno not in (errno.ENOBUFS, errno.ECONNREFUSED):
                    raise
                ok = ok and exc.errno == errno.ECONNREFUSED
        return ok

    def _recv_nowait(self) -> Received | None:
        counters = self.counters
        while True:
            try:
                n, ancdata, flags, addr = self._sock.recvmsg_into(self._bufs, ANC_SIZE)
            except (BlockingIOError, InterruptedError):
                return None
            except ConnectionRefusedError:  # ICMP error queued for an earlier send: not a frame
                continue
            if flags & socket.MSG_TRUNC or n > MAX_FRAME:
                counters.dropped_oversize += 1
                continue
            if n < MIN_FRAME:
                counters.dropped_short += 1
                continue
            counters.recv_frames += 1
            counters.recv_bytes += n
            return Received(self._view[:n], kernel_stamp_ns(ancdata), addr, self._node_of.get(addr))

    def _close(self) -> None:
        self._bufs.clear()
        self._sock.close()

