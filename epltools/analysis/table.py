"""The single decoding pass: POWERLINK header octets of every frame as numpy columns.

The cyclic frames (SoC, PReq, PRes, SoA) are most of a capture, and all the timing analysis
needs of them is MessageType, Dst, Src and octet 3 (NMTStatus of PRes/SoA). Those are gathered
for all frames at once, and the checks `epl.frames.decode` makes on these four types are
repeated here as vector tests. Only the frames that fail them, and the ASnd frames (whose
services need the full codec: NMTStatus of Ident/StatusResponse, NMT commands, SDO checks),
go through `epl.frames.decode` one by one, so an undecodable frame is named by the same
DecodeError field the codec gives, and the hot pass never disagrees with it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from epl import frames as F
from epltools.analysis.capture import Capture
from epltools.analysis.link import KIND_COPY, KIND_OTHER, Located
from epl.constants import MessageType, RequestedServiceId

SOC, PREQ, PRES, SOA, ASND = (int(m) for m in (MessageType.SOC, MessageType.PREQ,
                                               MessageType.PRES, MessageType.SOA,
                                               MessageType.ASND))
_SOA_SERVICES = np.array([int(s) for s in RequestedServiceId])

#: NMT state sources in the timeline
SRC_PRES, SRC_SOA, SRC_IDENT, SRC_STATUS = 0, 1, 2, 3
SOURCE_NAMES = ("PRes", "SoA", "IdentResponse", "StatusResponse")


@dataclass(frozen=True, slots=True)
class NmtCommandSeen:
    t_ns: int
    command: str  # NMTCommandId name
    targets: tuple[int, ...]  # node IDs; (255,) for a broadcast plain command


@dataclass(frozen=True, slots=True)
class FrameTable:
    """Valid POWERLINK frames in time order, one column per header field."""

    t: np.ndarray  # int64 ns
    mt: np.ndarray  # int16 MessageType
    dst: np.ndarray  # int16
    src: np.ndarray  # int16
    status: np.ndarray  # int16: NMTStatus of PRes/SoA/Ident/StatusResponse, -1 otherwise
    service: np.ndarray  # int16: ASnd ServiceID, -1 otherwise
    commands: tuple[NmtCommandSeen, ...]
    records: int  # records in the file
    other: dict[str, int]  # records that are not POWERLINK, by reason
    undecodable: dict[str, int]  # POWERLINK frames the codec rejects, by DecodeError field
    truncated: int


def _u8(buf: np.ndarray, off: np.ndarray, length: np.ndarray, k: int) -> np.ndarray:
    ok = length > k
    return np.where(ok, buf[np.where(ok, off + k, 0)], 0).astype(np.int64)


def _le(buf: np.ndarray, off: np.ndarray, length: np.ndarray, k: int, n: int) -> np.ndarray:
    v = np.zeros(len(off), dtype=np.int64)
    for i in range(n):
        v |= _u8(buf, off, length, k + i) << (8 * i)
    return v


def hot_valid(buf: np.ndarray, off: np.ndarray, length: np.ndarray,
              mt: np.ndarray) -> np.ndarray:
    """True where a SoC/PReq/PRes/SoA passes every check `epl.frames.decode` makes on it."""
    ok = np.zeros(len(off), dtype=bool)
    soc = (mt == SOC) & (length >= 22)
    ok |= soc & (_le(buf, off, length, 10, 4) < 1_000_000_000)
    pdo = ((mt == PREQ) | (mt == PRES)) & (length >= 10)
    size = _le(buf, off, length, 8, 2)
    ok |= pdo & (size <= F.MAX_PDO_PAYLOAD) & (10 + size <= length)
    ok |= (mt == SOA) & (length >= 9) & np.isin(_u8(buf, off, length, 6), _SOA_SERVICES)
    return ok


def build(cap: Capture, loc: Located) -> FrameTable:
    sel = np.flatnonzero((loc.kind != KIND_OTHER) & (loc.kind != KIND_COPY))
    t = cap.t_ns[sel]
    if len(t) > 1 and np.any(np.diff(t) < 0):  # pcapng with several interfaces, or a reorder
        order = np.argsort(t, kind="stable")
        sel, t = sel[order], t[order]
    off, length = loc.off[sel], loc.length[sel]
    buf = cap.buf
    b0 = _u8(buf, off, length, 0)
    mt = np.where(length >= 3, b0 & 0x7F, -1)
    dst, src, b3 = (_u8(buf, off, length, k) for k in (1, 2, 3))

    valid = hot_valid(buf, off, length, mt)
    status = np.where(valid & ((mt == PRES) | (mt == SOA)), b3, -1)
    service = np.full(len(sel), -1, dtype=np.int64)

    undecodable: dict[str, int] = {}
    commands: list[NmtCommandSeen] = []
    mv = memoryview(cap.raw)
    for i in np.flatnonzero(~valid).tolist():
        o = int(off[i])
        try:
            fr = F.decode(mv[o:o + int(length[i])])
        except F.DecodeError as exc:
            undecodable[exc.field] = undecodable.get(exc.field, 0) + 1
            continue
        valid[i] = True
        if fr.MESSAGE_TYPE != MessageType.ASND:
            continue  # the vector checks are stricter than the codec here: keep the frame
        service[i] = int(fr.SERVICE_ID)
        if isinstance(fr, (F.IdentResponse, F.StatusResponse)):
            status[i] = fr.nmt_status
        elif isinstance(fr, F.NMTCommand):
            cid = F.NMTCommandId(fr.command_id)
            targets = tuple(sorted(fr.node_list)) if cid.is_extended else (fr.dst,)
            commands.append(NmtCommandSeen(int(t[i]), cid.name, targets))

    keep = np.flatnonzero(valid)
    i16 = np.int16
    return FrameTable(t[keep], mt[keep].astype(i16), dst[keep].astype(i16),
                      src[keep].astype(i16), status[keep].astype(i16),
                      service[keep].astype(i16), tuple(commands), len(cap), dict(loc.other),
                      undecodable, cap.truncated)


def status_source(table: FrameTable) -> np.ndarray:
    """Which frame type each NMTStatus came from (SRC_*), -1 where there is none."""
    src = np.full(len(table.t), -1, dtype=np.int8)
    src[table.mt == PRES] = SRC_PRES
    src[table.mt == SOA] = SRC_SOA
    src[table.service == int(F.ServiceId.IDENT_RESPONSE)] = SRC_IDENT
    src[table.service == int(F.ServiceId.STATUS_RESPONSE)] = SRC_STATUS
    src[table.status < 0] = -1
    return src
