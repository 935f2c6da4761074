"""Replaying peers: an openPOWERLINK MN or CN played back from a capture of what it sent
(tests/vectors/openpowerlink/), so our nodes meet its frames without openPOWERLINK at hand.

* :class:`ReplayedMn` sends the MN's frames of a capture, in their order, to our CN;
* :class:`ReplayedCn` answers our MN as the captured CN did: each request of our MN gets the
  next captured answer of its kind (IdentResponse, StatusResponse, SDO) and each PReq a captured
  PRes of the state the peer is in; the NMT commands of our MN move that state as DS 301's CN
  table does. Only the NMTStatus octet of an answer is set to the peer's state (captured answers
  of other states would be a lie about the state our MN put it in).
"""
from __future__ import annotations

import collections
from dataclasses import dataclass, field
from pathlib import Path

from epl.constants import ETH_HEADER_LEN, ETHERTYPE_EPL, MessageType, NMTCommandId, NMTState
from epl.constants import RequestedServiceId as R
from epl.constants import ServiceId
from epltools.pcap import read_pcap

S = NMTState
MN = 240


def powerlink_frames(path: str | Path) -> list[bytes]:
    """The POWERLINK frames (from MessageType on) of a pcap, in order."""
    out = []
    with open(path, "rb") as f:
        for rec in read_pcap(f):
            d = bytes(rec.data)
            if len(d) > ETH_HEADER_LEN and int.from_bytes(d[12:14], "big") == ETHERTYPE_EPL:
                out.append(d[ETH_HEADER_LEN:])
    return out


def sent_by(frames: list[bytes], node: int) -> list[bytes]:
    return [f for f in frames if f[2] == node]


class ReplayedMn:
    """The MN's frames of a capture, handed to a CN one by one (``frames``, in order)."""

    def __init__(self, frames: list[bytes]) -> None:
        self.frames = sent_by(frames, MN)

    def __iter__(self):
        return iter(self.frames)


_COMMAND_STATE = {
    NMTCommandId.NMT_ENABLE_READY_TO_OPERATE: ({S.PRE_OPERATIONAL_2}, S.READY_TO_OPERATE),
    NMTCommandId.NMT_START_NODE: ({S.READY_TO_OPERATE}, S.OPERATIONAL),
    NMTCommandId.NMT_STOP_NODE: ({S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE, S.OPERATIONAL},
                                 S.STOPPED),
    NMTCommandId.NMT_ENTER_PRE_OPERATIONAL_2: ({S.READY_TO_OPERATE, S.OPERATIONAL, S.STOPPED},
                                               S.PRE_OPERATIONAL_2),
}
_RESETS = {NMTCommandId.NMT_RESET_NODE, NMTCommandId.NMT_RESET_COMMUNICATION,
           NMTCommandId.NMT_RESET_CONFIGURATION, NMTCommandId.NMT_SW_RESET}


@dataclass
class ReplayedCn:
    """A CN that answers our MN from a capture of what a CN sent."""

    frames: list[bytes]
    node: int = 1
    state: NMTState = S.NOT_ACTIVE
    answers: dict[str, collections.deque] = field(default_factory=dict)
    sdo_due: int = 0  # SDO frames of our MN not answered yet
    counters: collections.Counter = field(default_factory=collections.Counter)

    def __post_init__(self) -> None:
        own = sent_by(self.frames, self.node)
        kinds: dict[str, list[bytes]] = collections.defaultdict(list)
        self.pres: dict[int, bytes] = {}
        for f in own:
            mt = f[0] & 0x7F
            if mt == MessageType.PRES:
                self.pres.setdefault(f[3], f)
            elif mt == MessageType.ASND:
                kinds[{ServiceId.IDENT_RESPONSE: "ident", ServiceId.STATUS_RESPONSE: "status",
                       ServiceId.SDO: "sdo"}.get(f[3], "other")].append(f)
        self._all = {k: list(v) for k, v in kinds.items()}
        self.answers = {k: collections.deque(v) for k, v in kinds.items()}
        if not self.pres or not self._all.get("ident"):
            raise ValueError(f"the capture holds no PRes or IdentResponse of node {self.node}")

    def _next(self, kind: str) -> bytes | None:
        q = self.answers.get(kind)
        if not q:
            if kind == "sdo" or not self._all.get(kind):
                return None  # the captured SDO exchange is played once
            q = self.answers[kind] = collections.deque(self._all[kind])
        return q.popleft()

    def _with_state(self, f: bytes, offset: int) -> bytes:
        b = bytearray(f)
        b[offset] = int(self.state)
        return bytes(b)

    def handle(self, f: bytes) -> bytes | None:
        """One frame of our MN; the answer to send, if any."""
        mt = f[0] & 0x7F
        if mt == MessageType.SOC:
            if self.state == S.NOT_ACTIVE:
                self.state = S.PRE_OPERATIONAL_1
            if self.state == S.PRE_OPERATIONAL_1:
                self.state = S.PRE_OPERATIONAL_2
            return None
        if mt == MessageType.SOA:
            if self.state == S.NOT_ACTIVE:
                self.state = S.PRE_OPERATIONAL_1
            if f[7] != self.node:
                return None
            svc = f[6]
            if svc == R.IDENT_REQUEST:
                a = self._next("ident")
                return self._with_state(a, 6) if a else None
            if svc == R.STATUS_REQUEST:
                a = self._next("status")
                return self._with_state(a, 6) if a else None
            if svc == R.UNSPECIFIED_INVITE and self.sdo_due > 0:
                self.sdo_due -= 1
                return self._next("sdo")
            return None
        if mt == MessageType.PREQ and f[1] == self.node:
            if self.state not in (S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE, S.OPERATIONAL):
                return None
            p = self.pres.get(int(self.state)) or next(iter(self.pres.values()))
            self.counters["pres"] += 1
            return self._with_state(p, 3)
        if mt == MessageType.ASND and f[1] in (self.node, 255):
            if f[3] == ServiceId.SDO and f[1] == self.node:
                self.sdo_due += 1
                # a frame that asks for an acknowledgement gets the captured one that follows
            elif f[3] == ServiceId.NMT_COMMAND:
                cmd = f[4]
                self.counters[f"nmt_{cmd:02x}"] += 1
                if cmd in _RESETS:
                    self.state = S.NOT_ACTIVE
                elif cmd in _COMMAND_STATE and self.state in _COMMAND_STATE[cmd][0]:
                    self.state = _COMMAND_STATE[cmd][1]
        return None
