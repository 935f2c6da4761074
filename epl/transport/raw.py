"""POWERLINK on real Ethernet: an AF_PACKET socket bound to one interface and EtherType 0x88AB.

Addressing (DS 301 §4.6.1.1). Multicast frames go to the C_DLL_MULTICAST_* MACs of
:class:`~epl.transport.base.Group`; the socket joins them with PACKET_ADD_MEMBERSHIP so a real NIC
passes them. A unicast frame (PReq to a CN, ASnd to one node) goes to the node's MAC. The cell's
scheme gives node N the locally administered unicast MAC ``02:45:50:4C:00:NN`` (octets 1-3 spell
"EPL"; :func:`node_mac`), which :mod:`epltools.netns` sets on every node's interface. On other
interfaces (a container with its own MAC) the transport *learns* a node's MAC from the frames it
hears, as an MN learns a CN's from its IdentResponse: a source MAC outside the scheme is bound to
the frame's Source octet. Frames are sent with the interface's own MAC as source.

Receiving: the kernel stamps each frame (SO_TIMESTAMPNS, CLOCK_REALTIME ns) and the stamp comes
with the frame through ``recvmsg_into`` ancillary data into one reusable buffer. A packet socket
on a veth sees what a NIC would filter out (flooded unicast for other MACs, groups not joined):
those are dropped and counted in ``dropped_not_ours``, so a node behaves as on a real NIC.
PACKET_IGNORE_OUTGOING keeps a node from hearing its own frames. Frames shorter than the Ethernet
minimum are padded with zeros to 60 octets on send, so received frames carry that padding.

:class:`RawCapture` is the capture-only twin: every 0x88AB frame, outgoing ones included, whole
(Ethernet header first), with kernel stamps, for writing pcaps.
"""
from __future__ import annotations

import ctypes
import errno
import fcntl
import mmap
import select
import socket
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Protocol

from epl.clock import now_ns
from epl.constants import ETH_HEADER_LEN, ETH_MIN_FRAME, ETHERTYPE_EPL, MessageType, NodeId
from epl.transport.base import (
    ALL_GROUPS,
    MAX_FRAME,
    MIN_FRAME,
    Destination,
    Group,
    Pollable,
    Received,
    Transport,
    TxFrame,
    check_node_id,
)

# Linux <linux/if_packet.h>, <asm-generic/socket.h>: not all are in Python 3.11's socket module
SOL_PACKET = 263
PACKET_ADD_MEMBERSHIP = 1
PACKET_MR_MULTICAST = 0
PACKET_IGNORE_OUTGOING = 23
SO_TIMESTAMPNS = 35  # SO_TIMESTAMPNS_OLD; on 64-bit its timespec is two int64 like _NEW's
SCM_TIMESTAMPNS = SO_TIMESTAMPNS
SO_RCVBUFFORCE = 33
PACKET_HOST, PACKET_BROADCAST, PACKET_MULTICAST, PACKET_OTHERHOST, PACKET_OUTGOING = range(5)

#: first five octets of a node MAC in the cell's scheme: locally administered, unicast, "EPL"
NODE_MAC_PREFIX = b"\x02EPL\x00"
_ETHERTYPE = ETHERTYPE_EPL.to_bytes(2, "big")
_TIMESPEC = struct.Struct("qq")
ANC_SIZE = socket.CMSG_SPACE(_TIMESPEC.size)
_PACKET_MREQ = struct.Struct("iHH8s")  # struct packet_mreq
_PAD = bytes(ETH_MIN_FRAME - ETH_HEADER_LEN)
_MIN_PAYLOAD = ETH_MIN_FRAME - ETH_HEADER_LEN
#: default receive buffer: about 2 s of a 1 ms cycle's frames, so a stall loses nothing
DEFAULT_RCVBUF = 4 << 20


def node_mac(node_id: int) -> bytes:
    """The cell's MAC of node `node_id`: 02:45:50:4C:00:NN."""
    return NODE_MAC_PREFIX + bytes((check_node_id(node_id),))


def format_mac(mac: bytes) -> str:
    return ":".join(f"{b:02x}" for b in mac)


def kernel_stamp_ns(ancdata: list[tuple[int, int, bytes]]) -> int:
    """The SO_TIMESTAMPNS stamp (CLOCK_REALTIME ns) in recvmsg ancillary data."""
    for level, kind, data in ancdata:
        if level == socket.SOL_SOCKET and kind == SCM_TIMESTAMPNS:
            sec, nsec = _TIMESPEC.unpack_from(data)
            return sec * 1_000_000_000 + nsec
    return now_ns()  # the kernel always stamps when SO_TIMESTAMPNS is on; be safe anyway


# classic BPF: accept the frame if its EtherType (octets 12-13) is 0x88AB, else drop it
_BPF_EPL = [(0x28, 0, 0, 12), (0x15, 0, 1, ETHERTYPE_EPL), (0x06, 0, 0, 0xFFFF), (0x06, 0, 0, 0)]
SO_ATTACH_FILTER = 26
ETH_P_ALL = 0x0003


def _attach_filter(sock: socket.socket, insns: list[tuple[int, int, int, int]]) -> None:
    code = b"".join(struct.pack("HBBI", *insn) for insn in insns)
    buf = ctypes.create_string_buffer(code)
    prog = struct.pack("HL", len(insns), ctypes.addressof(buf))  # struct sock_fprog
    sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, prog)


def _attach_epl_filter(sock: socket.socket) -> None:
    _attach_filter(sock, _BPF_EPL)


# classic BPF opcodes used below
_LDH_ABS, _LDB_ABS, _ALU_AND_K, _JEQ_K, _RET_K = 0x28, 0x30, 0x54, 0x15, 0x06
_ACCEPT, _DROP = 0xFFFF, 0
#: octets from the Ethernet header's start: POWERLINK's MessageType, Destination, and the SoA's
#: RequestedServiceTarget (DS 301 §4.6.1.1: MType 0, Dst 1, Src 2; SoA: target at 7)
_OFF_MTYPE, _OFF_DST, _OFF_SOA_TARGET = 14, 15, 21
#: one instruction: (label, opcode, k, jump-if-true label, jump-if-false label), None = next
_Insn = tuple[str | None, int, int, str | None, str | None]


def _assemble(prog: list[_Insn]) -> list[tuple[int, int, int, int]]:
    """Labels to the relative jump offsets of classic BPF (code, jt, jf, k)."""
    where = {label: i for i, (label, *_rest) in enumerate(prog) if label}
    out = []
    for i, (_label, code, k, jt, jf) in enumerate(prog):
        if code == _JEQ_K:
            out.append((code, where[jt] - i - 1 if jt else 0, where[jf] - i - 1 if jf else 0,
                        int(k)))
        else:
            out.append((code, 0, 0, int(k)))
    return out


def _mtype_prologue() -> list[_Insn]:
    return [(None, _LDH_ABS, 12, None, None),
            (None, _JEQ_K, ETHERTYPE_EPL, None, "drop"),
            (None, _LDB_ABS, _OFF_MTYPE, None, None),
            (None, _ALU_AND_K, 0x7F, None, None)]


_EPILOGUE: list[_Insn] = [("accept", _RET_K, _ACCEPT, None, None),
                          ("drop", _RET_K, _DROP, None, None)]

#: classic BPF: POWERLINK SoC frames only (a CN's deferred socket)
SOC_ONLY_FILTER = _assemble(
    [*_mtype_prologue(), (None, _JEQ_K, MessageType.SOC, "accept", "drop"), *_EPILOGUE])


def cn_slot_filter(node_id: int, *, soc: bool = True) -> list[tuple[int, int, int, int]]:
    """The kernel-side receive filter of a CN that consumes no cross traffic.

    What a POWERLINK NIC's frame filter does in hardware: the node wakes for the frames it acts
    on, every SoC, its own PReq, an SoA that invites it, an ASnd to it or to all, and no other
    (another CN's PRes, an SoA inviting someone else). Without it a CN of this cell woke five
    times a cycle (three of them for nothing); other message types pass, so the node still
    counts what it cannot use.

    ``soc=False``: drop the SoC too, for a port that reads it from a deferred socket
    (:data:`SOC_ONLY_FILTER`, the ``deferred_filter`` of :class:`RawTransport`).
    """
    n = node_id & 0xFF
    mt = MessageType
    return _assemble([
        *_mtype_prologue(),
        (None, _JEQ_K, mt.SOC, "accept" if soc else "drop", None),
        (None, _JEQ_K, mt.PREQ, "accept", None),  # unicast: only ours reach the port
        (None, _JEQ_K, mt.PRES, "drop", None),
        (None, _JEQ_K, mt.SOA, None, "asnd"),
        (None, _LDB_ABS, _OFF_SOA_TARGET, None, None),
        (None, _JEQ_K, n, "accept", "drop"),
        ("asnd", _JEQ_K, mt.ASND, None, "accept"),
        (None, _LDB_ABS, _OFF_DST, None, None),
        (None, _JEQ_K, n, "accept", None),
        (None, _JEQ_K, NodeId.BROADCAST, "accept", "drop"),
        *_EPILOGUE,
    ])


#: classic BPF ancillary loads (<linux/filter.h>: SKF_AD_OFF + SKF_AD_PKTTYPE / _IFINDEX): the
#: frame's packet type (PACKET_OUTGOING = 4) and the interface it was seen on
_LDW_ABS, _PACKET_OUTGOING, _PACKET_STATISTICS = 0x20, 4, 6
_AD_PKTTYPE, _AD_IFINDEX = (-0x1000 + 4) & 0xFFFFFFFF, (-0x1000 + 8) & 0xFFFFFFFF


def capture_filter(*, ingress_only: bool = False,
                   exclude_ifindex: Iterable[int] = ()) -> list[tuple[int, int, int, int]]:
    """The kernel-side filter of a capture: POWERLINK frames, without the copies it does not
    keep (each leaving every bridge port it is flooded to, the bridge's own interface).

    In a bridge's namespace one frame is seen once entering the bridge and once leaving each
    other port: in the cell 3.3 ring slots for every frame kept (206,488 for 63,440 in 8 s), each
    a wake-up and a Python loop turn, and the ring overflowed when the capture thread shared
    `eplcell up`'s interpreter (whole cycles missing from the pcap, read as skipped cycles).
    """
    prog: list[_Insn] = [(None, _LDH_ABS, 12, None, None),
                         (None, _JEQ_K, ETHERTYPE_EPL, None, "drop")]
    if ingress_only:
        prog += [(None, _LDW_ABS, _AD_PKTTYPE, None, None),
                 (None, _JEQ_K, _PACKET_OUTGOING, "drop", None)]
    excluded = sorted(set(exclude_ifindex))
    if excluded:
        prog.append((None, _LDW_ABS, _AD_IFINDEX, None, None))
        prog += [(None, _JEQ_K, i, "drop", None) for i in excluded]
    return _assemble([*prog, *_EPILOGUE])


def _packet_socket(ifname: str | None, rcvbuf: int, *, tap: bool = False,
                   ring: int = 0) -> socket.socket:
    """A non-blocking packet socket with kernel stamps.

    ``tap``: hear frames as taps do (ETH_P_ALL, filtered to 0x88AB by BPF): that is how a bridge
    port's frames are seen at all, since the bridge consumes them before per-protocol delivery,
    and how outgoing frames are seen. ``ring``: set up a TPACKET_V2 receive ring of about that
    many octets before binding (:class:`RxRing` maps it).
    """
    proto = ETH_P_ALL if tap else ETHERTYPE_EPL
    try:
        sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(proto))
    except PermissionError as exc:
        raise PermissionError(
            exc.errno, "raw POWERLINK sockets need CAP_NET_RAW (root, or a user namespace of "
            "your own); without it use 'udp'") from None
    try:
        if tap:
            _attach_epl_filter(sock)
        if ring:
            sock.setsockopt(SOL_PACKET, PACKET_VERSION, TPACKET_V2)
            octets = ring_octets(ring)
            sock.setsockopt(SOL_PACKET, PACKET_RX_RING, struct.pack(
                "IIII", RING_BLOCK, octets // RING_BLOCK, RING_FRAME, octets // RING_FRAME))
        if ifname:  # unbound, the socket hears the protocol on every interface
            sock.bind((ifname, proto))
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        if not ring:
            try:  # root may exceed net.core.rmem_max; others get what rmem_max allows
                sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, rcvbuf)
            except PermissionError:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        sock.setblocking(False)
    except BaseException:
        sock.close()
        raise
    return sock


# <linux/if_packet.h>: the TPACKET_V2 receive ring (what libpcap reads, and openPOWERLINK's
# pcap driver through it): the kernel writes each frame into the next slot of a ring mapped
# into the process and flips the slot's status word; reading a frame is a memory access, not a
# system call, and an empty ring costs one word compare instead of a failing recvmsg.
PACKET_VERSION, PACKET_RX_RING, TPACKET_V2 = 10, 5, 1
TP_STATUS_USER, TP_STATUS_COPY = 1, 2
#: slot size (a whole Ethernet frame + tpacket2_hdr + sockaddr_ll fits) and ring block size
RING_FRAME, RING_BLOCK = 2048, 1 << 16
#: a slot's stride in 32-bit words (its status word is the first)
_STRIDE = RING_FRAME // 4
#: struct tpacket2_hdr: tp_status, tp_len, tp_snaplen, tp_mac, tp_net, tp_sec, tp_nsec, vlan
_TP2_HDR = struct.Struct("IIIHHII")
#: sockaddr_ll follows the header at TPACKET_ALIGN(sizeof(tpacket2_hdr)) = 32; its
#: sll_pkttype is octet 10 of it
_SLL_PKTTYPE = 32 + 10
#: sockaddr_ll's sll_ifindex (after sll_family and sll_protocol)
_SLL_IFINDEX = struct.Struct("4xi")
_SIOCGIFNAME = 0x8910


class OversizeCount(Protocol):
    """Where a ring counts the frames it drops as larger than a slot."""

    dropped_oversize: int


class RxRing:
    """A TPACKET_V2 receive ring: :meth:`next` hands out the next frame in place.

    The slot handed out last stays the process's until the next call (the frame's memoryview
    points into it), then goes back to the kernel. A frame larger than a slot is skipped and
    counted in its owner's ``dropped_oversize``.
    """

    __slots__ = ("mm", "view", "words", "frames", "i", "held", "t_ns", "ptype", "off",
                 "counts", "_stride")

    def __init__(self, sock: socket.socket, size: int, counts: OversizeCount) -> None:
        self.mm = mmap.mmap(sock.fileno(), size, mmap.MAP_SHARED,
                            mmap.PROT_READ | mmap.PROT_WRITE)
        self.view = memoryview(self.mm)
        self.words = self.view.cast("I")
        self.frames = size // RING_FRAME
        self._stride = RING_FRAME // 4
        self.i = 0
        self.held = -1
        self.t_ns = 0
        self.ptype = 0
        self.off = 0  # the slot of the frame handed out last (its sockaddr_ll is at off + 32)
        self.counts = counts

    def next(self) -> memoryview | None:
        """The next frame (Ethernet header first), or None when the ring is empty."""
        words, stride = self.words, self._stride
        if self.held >= 0:
            words[self.held * stride] = 0  # TP_STATUS_KERNEL: the slot is the kernel's again
            self.held = -1
        i = self.i
        while True:
            status = words[i * stride]
            if not status & TP_STATUS_USER:
                return None
            off = i * RING_FRAME
            _st, length, snap, mac, _net, sec, nsec = _TP2_HDR.unpack_from(self.mm, off)
            nxt = i + 1
            self.i = i = 0 if nxt == self.frames else nxt
            if status & TP_STATUS_COPY or snap < length:  # larger than the slot: truncated
                words[off // 4] = 0
                self.counts.dropped_oversize += 1
                continue
            self.held = off // RING_FRAME
            self.off = off
            self.t_ns = sec * 1_000_000_000 + nsec
            self.ptype = self.view[off + _SLL_PKTTYPE]
            return self.view[off + mac:off + mac + snap]

    def flush(self) -> None:
        """Give every queued frame back to the kernel (frames from before a filter was set)."""
        while self.next() is not None:
            pass
        if self.held >= 0:
            self.words[self.held * self._stride] = 0
            self.held = -1

    def close(self) -> None:
        """Unmap the ring; a frame view still held elsewhere keeps the mapping until it dies."""
        self.words.release()
        try:
            self.view.release()
            self.mm.close()
        except BufferError:  # views of frames still exported: unmapped with the last of them
            pass


#: errors of a link that is down (cable pulled, interface set down): counted, not raised
_LINK_DOWN_ERRNOS = frozenset({errno.ENETDOWN, errno.ENXIO, errno.ENODEV})
_LOST_SEND_ERRNOS = _LINK_DOWN_ERRNOS | {errno.ENOBUFS}


class RawTransport(Transport):
    """One node's POWERLINK port on Ethernet interface `ifname` (needs CAP_NET_RAW).

    ``groups``: the multicast groups to join (default all four); ``macs``: node ID -> MAC for nodes
    outside the scheme; ``learn``: bind unknown source MACs to the frame's Source node ID;
    ``kernel_filter``: a classic BPF program (e.g. :func:`cn_slot_filter`) that drops, in the
    kernel and without waking the node, the frames it would ignore; ``deferred_filter``: the
    frames it accepts queue on a second socket that never wakes the node and is read first
    whenever the node reads. A CN defers its SoC this way: it needs every SoC (loss of SoC,
    the cycle's time) but acts only on its PReq, so one wake-up a cycle does instead of two.
    Frames arrive through a TPACKET_V2 ring (:class:`RxRing`) of ``rcvbuf`` octets per socket.
    """

    name = "raw"

    def __init__(
        self,
        ifname: str,
        node_id: int,
        *,
        groups: Iterable[Group] = ALL_GROUPS,
        macs: Mapping[int, bytes] | None = None,
        learn: bool = True,
        rcvbuf: int = DEFAULT_RCVBUF,
        kernel_filter: list[tuple[int, int, int, int]] | None = None,
        deferred_filter: list[tuple[int, int, int, int]] | None = None,
    ) -> None:
        super().__init__(node_id)
        self.ifname = ifname
        self._sock = _packet_socket(ifname, rcvbuf, ring=rcvbuf)
        self._deferred: socket.socket | None = None
        self._rings: list[RxRing] = []
        try:
            self._ring = self._map(self._sock, rcvbuf)
            if kernel_filter:
                _attach_filter(self._sock, kernel_filter)
                self._ring.flush()  # frames queued before the filter was attached
            self._dring: RxRing | None = None
            if deferred_filter:
                size = min(rcvbuf, DEFERRED_RING)
                self._deferred = _packet_socket(ifname, size, ring=size)
                self._dring = self._map(self._deferred, size)
                self._deferred.setsockopt(SOL_PACKET, PACKET_IGNORE_OUTGOING, 1)
                _attach_filter(self._deferred, deferred_filter)
                self._dring.flush()
            self._sock.setsockopt(SOL_PACKET, PACKET_IGNORE_OUTGOING, 1)
            self.mac: bytes = self._sock.getsockname()[4]
            ifindex = socket.if_nametoindex(ifname)
            self.groups = frozenset(groups)
            for group in self.groups:
                if group is not Group.BROADCAST:
                    mreq = _PACKET_MREQ.pack(ifindex, PACKET_MR_MULTICAST, 6, group.value)
                    self._sock.setsockopt(SOL_PACKET, PACKET_ADD_MEMBERSHIP, mreq)
        except BaseException:
            self._release()
            raise
        self._fd = self._sock.fileno()
        self._joined = frozenset(g.value for g in self.groups)
        self._learn = learn
        # node ID <-> MAC; the scheme is pre-filled so the hot path is one dict lookup
        self._mac_of: dict[int, bytes] = {n: NODE_MAC_PREFIX + bytes((n,)) for n in range(1, 255)}
        self._node_of: dict[bytes, int] = {m: n for n, m in self._mac_of.items()}
        self._headers: dict[Destination, bytes] = {}
        self._tx: list[TxFrame] = []  # the prebuilt frames, whose headers follow MAC learning
        for n, m in (macs or {}).items():
            self._bind_mac(check_node_id(n), bytes(m))
        self._pad = memoryview(_PAD)

    def _map(self, sock: socket.socket, size: int) -> RxRing:
        ring = RxRing(sock, ring_octets(size), self.counters)
        self._rings.append(ring)
        return ring

    # -- addressing --------------------------------------------------------------------------
    def _bind_mac(self, node: int, mac: bytes) -> None:
        old = self._mac_of.get(node)
        if old is not None and self._node_of.get(old) == node:
            del self._node_of[old]
        self._mac_of[node] = mac
        self._node_of[mac] = node
        self._headers.pop(node, None)
        for tx in self._tx:
            if tx.dst == node:
                tx.set_head(self._header(node))

    def mac_of(self, node_id: int) -> bytes:
        """The MAC a unicast frame to `node_id` goes to (scheme, configured or learned)."""
        return self._mac_of[check_node_id(node_id)]

    def _header(self, dst: Destination) -> bytes:
        mac = dst.value if isinstance(dst, Group) else self._mac_of[dst]
        header = self._headers[dst] = mac + self.mac + _ETHERTYPE
        return header

    # -- Transport ---------------------------------------------------------------------------
    def fileno(self) -> int:
        return self._sock.fileno()

    def _send(self, frame: bytes | bytearray | memoryview, dst: Destination) -> bool:
        header = self._headers.get(dst) or self._header(dst)
        short = _MIN_PAYLOAD - len(frame)
        parts = (header, frame, self._pad[:short]) if short > 0 else (header, frame)
        return self._sendmsg(parts)

    def _sendmsg(self, parts) -> bool:
        try:
            self._sock.sendmsg(parts)
        except (BlockingIOError, InterruptedError):
            return False
        except OSError as exc:
            # ENOBUFS: queue full; ENETDOWN/ENXIO: our link is down (a pulled cable): the
            # frame is lost and counted, the node lives on, as a real NIC's driver would
            if exc.errno in _LOST_SEND_ERRNOS:
                if exc.errno != errno.ENOBUFS:
                    self.counters.link_down_events += 1
                return False
            raise
        return True

    def tx_frame(self, dst: Destination, capacity: int) -> TxFrame:
        tx = super().tx_frame(dst, capacity)
        tx = TxFrame(tx.dst, capacity, head=self._header(tx.dst), min_wire=ETH_MIN_FRAME)
        self._tx.append(tx)
        return tx

    def send_tx(self, tx: TxFrame) -> None:
        """One ``send`` of the whole prebuilt Ethernet frame."""
        if self._closed:
            raise ValueError(f"raw transport of node {self.node_id} is closed")
        if self._sendmsg((tx.wire,)):
            c = self.counters
            c.sent_frames += 1
            c.sent_bytes += tx.length
        else:
            self.counters.dropped_send += 1

    def wait(self, timeout: float, wake: bool = True) -> None:
        select.select((self._fd, *self.wake_fds) if wake else (self._fd,), (), (), timeout)

    def next_frame(self) -> memoryview | None:
        """The next valid frame from the deferred ring, then the main ring (no system call;
        an empty ring with no slot held costs one word compare here)."""
        d = self._dring
        if d is not None and (d.held >= 0 or d.words[d.i * _STRIDE] & TP_STATUS_USER):
            f = self._accept(d)
            if f is not None:
                return f
        r = self._ring
        if r.held < 0 and not r.words[r.i * _STRIDE] & TP_STATUS_USER:
            return None
        return self._accept(r)

    def _accept(self, ring: RxRing) -> memoryview | None:
        counters = self.counters
        while True:
            f = ring.next()
            if f is None:
                return None
            n = len(f)
            if n < ETH_HEADER_LEN + MIN_FRAME:
                counters.dropped_short += 1
                continue
            if f[12] != 0x88 or f[13] != 0xAB:
                counters.dropped_ethertype += 1
                continue
            ptype = ring.ptype
            if ptype == PACKET_OTHERHOST or (
                ptype == PACKET_MULTICAST and bytes(f[0:6]) not in self._joined
            ):
                counters.dropped_not_ours += 1
                continue
            src_mac = bytes(f[6:12])
            if src_mac == self.mac:
                # our own frame sent back by a hairpin bridge port (Docker with
                # --userland-proxy=false): a node never hears itself
                counters.dropped_own += 1
                continue
            if src_mac not in self._node_of and self._learn and 0 < f[ETH_HEADER_LEN + 2] < 255:
                self._bind_mac(f[ETH_HEADER_LEN + 2], src_mac)
            self._rx_src = src_mac
            counters.recv_frames += 1
            counters.recv_bytes += n - ETH_HEADER_LEN
            self.rx_t_ns = ring.t_ns
            return f[ETH_HEADER_LEN:]

    def _recv_nowait(self) -> Received | None:
        f = self.next_frame()
        if f is None:
            return None
        src_mac = self._rx_src
        return Received(f, self.rx_t_ns, src_mac, self._node_of.get(src_mac))

    def _release(self) -> None:
        for ring in self._rings:
            ring.close()
        self._rings.clear()
        self._sock.close()
        if self._deferred is not None:
            self._deferred.close()

    def _close(self) -> None:
        self._release()


#: the deferred (SoC) socket's ring: a few hundred frames are seconds of SoCs
DEFERRED_RING = 1 << 19


def ring_octets(size: int) -> int:
    """A ring of about `size` octets: whole blocks, at least one."""
    return max(RING_BLOCK, size - size % RING_BLOCK)


@dataclass(frozen=True, slots=True)
class Captured:
    """One captured Ethernet frame: header first, as a pcap record holds it.

    ``data`` is a view into the capture's reusable buffer, valid until its next ``recv``.
    """

    data: memoryview
    #: kernel timestamp, CLOCK_REALTIME ns (the pcap record's time)
    t_ns: int
    #: sent by this namespace (PACKET_OUTGOING) rather than received
    outgoing: bool
    #: the interface it was seen on
    ifname: str


def _ifindexes(names: Iterable[str]) -> list[int]:
    """The indexes of the named interfaces of this namespace that exist."""
    out = []
    for name in names:
        try:
            out.append(socket.if_nametoindex(name))
        except OSError:
            pass
    return out


class RawCapture(Pollable):
    """Every 0x88AB frame on `ifname` (None: on all interfaces of the namespace), in and out.

    ``ingress_only`` and ``exclude`` let a capture in the bridge namespace of :mod:`epltools.netns` see
    each frame of the segment exactly once: as it enters the bridge from its sender's port.
    Frames arrive through a TPACKET_V2 ring of ``rcvbuf`` octets: a capture of a 1 ms segment
    reads some 10,000 frames a second, which a recvmsg per frame would not keep up with on a
    loaded host (and frames lost by the capture would read as cycles lost by the cell).
    """

    def __init__(
        self,
        ifname: str | None = None,
        *,
        ingress_only: bool = False,
        exclude: Iterable[str] = (),
        rcvbuf: int = 64 << 20,
    ) -> None:
        self.dropped_oversize = 0
        self.frames = 0
        self._ring_stats = (0, 0)
        self._sock = _packet_socket(ifname, rcvbuf, tap=True, ring=rcvbuf)
        try:
            _attach_filter(self._sock, capture_filter(
                ingress_only=ingress_only, exclude_ifindex=_ifindexes(exclude)))
            self._ring = RxRing(self._sock, ring_octets(rcvbuf), self)
        except BaseException:
            self._sock.close()
            raise
        self._ingress_only = ingress_only
        self._exclude = frozenset(exclude)
        self._names: dict[int, str] = {}

    def fileno(self) -> int:
        return self._sock.fileno()

    def _ifname(self, ifindex: int) -> str:
        """The interface's name, asked of the socket (SIOCGIFNAME): it resolves the index in
        the socket's own namespace, whichever namespace the reading thread is in."""
        name = self._names.get(ifindex)
        if name is None:
            try:
                req = fcntl.ioctl(self._sock.fileno(), _SIOCGIFNAME,
                                  struct.pack("16si", b"", ifindex))
                name = req[:16].split(b"\0", 1)[0].decode()
            except OSError:  # the interface went away meanwhile
                name = f"if{ifindex}"
            self._names[ifindex] = name
        return name

    def _recv_nowait(self) -> Captured | None:
        ring = self._ring
        while True:
            f = ring.next()
            if f is None:
                return None
            if len(f) < ETH_HEADER_LEN or f[12] != 0x88 or f[13] != 0xAB:
                continue  # queued before the BPF filter was attached
            outgoing = ring.ptype == PACKET_OUTGOING
            if outgoing and self._ingress_only:
                continue
            name = self._ifname(_SLL_IFINDEX.unpack_from(ring.mm, ring.off + 32)[0])
            if name in self._exclude:
                continue
            self.frames += 1
            return Captured(f, ring.t_ns, outgoing, name)

    def recv(self, timeout: float | None = None) -> Captured | None:
        """The next captured frame, or None after `timeout` seconds."""
        return super().recv(timeout)

    def ring_stats(self) -> tuple[int, int]:
        """Since the capture began: the frames the kernel's filter let into the ring, and those
        it dropped because the ring was full (PACKET_STATISTICS, which resets when read)."""
        try:
            packets, drops = struct.unpack(
                "II", self._sock.getsockopt(SOL_PACKET, _PACKET_STATISTICS, 8))
        except OSError:  # closed
            return self._ring_stats
        self._ring_stats = (self._ring_stats[0] + packets, self._ring_stats[1] + drops)
        return self._ring_stats

    def lost(self) -> int:
        """Frames lost to a full ring since the capture began."""
        return self.ring_stats()[1]

    def close(self) -> None:
        self.ring_stats()
        self._ring.close()
        self._sock.close()

    def __enter__(self) -> RawCapture:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
