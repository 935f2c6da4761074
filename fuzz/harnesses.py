"""Fuzz targets: each takes arbitrary bytes and must never raise (except where noted).

Used by the atheris runner (`python -m fuzz.run NAME`) and by the regression tests, so a crash
found by either is replayed the same way. Input layout: a few leading octets choose the state
(NMT state of the node, the MN's view of its CNs), the rest is a sequence of frames, each a
length octet followed by that many octets.
"""
from __future__ import annotations

from collections.abc import Callable, Iterator

import epl
from epl.clock import mono_ns, now_ns
from epl.dll.cn import CnConfig, CnHooks, ControlledNode
from epl.constants import NMTState
from epl.dll.mn import CnBoot, CnSpec, ManagingNode, MnConfig
from epl.profiles import node_profile  # imported here, so atheris instruments them too
from epl.sdo.server import SdoServer
from epl.transport.memory import MemoryHub

S = NMTState
CN_STATES = (S.NOT_ACTIVE, S.PRE_OPERATIONAL_1, S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE,
             S.OPERATIONAL, S.STOPPED, S.BASIC_ETHERNET)
MN_STATES = (S.NOT_ACTIVE, S.PRE_OPERATIONAL_1, S.PRE_OPERATIONAL_2, S.READY_TO_OPERATE,
             S.OPERATIONAL)
BOOTS = tuple(CnBoot)
MAX_FRAMES = 16


def frames(data: bytes) -> Iterator[bytes]:
    """Split `data` into frames: a length octet, then that many octets (the last may be short)."""
    i = 0
    for _ in range(MAX_FRAMES):
        if i >= len(data):
            return
        n = data[i]
        yield data[i + 1:i + 1 + n]
        i += 1 + n


def decode(data: bytes) -> None:
    """The codec: DecodeError is the only way to refuse input; what it accepts encodes, and after
    that one normalisation (reserved octets zeroed) encoding and decoding are inverse.

    (Not ``decode(encode(f)) == f`` at once: an SDO command layer whose only non-zero octet is
    reserved decodes as a NIL command but encodes as none; see tests/faults/test_fuzz.py.)"""
    ethernet = bool(data[:1]) and data[0] & 1 == 1
    body = data[1:]
    try:
        frame = epl.decode(body, ethernet=ethernet)
    except epl.DecodeError:
        return
    first = epl.decode(epl.encode(frame))
    again = epl.decode(epl.encode(first))
    if again != first:
        raise AssertionError(f"round trip changed {first!r} into {again!r}")


def cn_receive(data: bytes) -> None:
    """A CN (with the drive's SDO server) in any NMT state gets arbitrary frames."""
    if not data:
        return
    with MemoryHub() as hub:
        t = hub.attach(2)
        hub.attach(240)
        queue: list = []
        sdo = SdoServer(node_profile("drive").object_dictionary(), lambda f: queue[0](f),
                        node_id=2)
        cn = ControlledNode(t, CnConfig(2, cycle_us=1000), CnHooks(asnd=sdo))
        queue.append(cn.queue_asnd)
        cn.nmt.state = CN_STATES[data[0] % len(CN_STATES)]
        cn._rebuild_pres()
        for f in frames(data[1:]):
            hub.inject(2, f, src=240)
            cn.poll(0)


def mn_receive(data: bytes) -> None:
    """The MN in any NMT state, with its two CNs at any boot step, gets arbitrary frames in the
    middle of a cycle (queued before the cycle, so PRes slots and the async phase see them)."""
    if len(data) < 2:
        return
    with MemoryHub() as hub:
        t = hub.attach(240)
        hub.attach(1)
        hub.attach(2)
        specs = [CnSpec(n, pres_timeout_us=50, vendor_id=0) for n in (1, 2)]
        mn = ManagingNode(t, specs, MnConfig(cycle_us=300, spin_us=0))
        mn.nmt.state = MN_STATES[data[0] % len(MN_STATES)]
        for k, view in enumerate(mn.cns.values()):
            view.boot = BOOTS[(data[1] >> (4 * k)) % len(BOOTS)]
        for f in frames(data[2:]):
            hub.inject(240, f, src=f[2] if len(f) > 2 else 0)
        mn._start_mono = mono_ns()
        for _ in range(2):
            mn._cycle(mono_ns(), now_ns())


def sdo_server(data: bytes) -> None:
    """The SDO server of the drive's OD: any sequence of SDO frames, with time passing between
    them (first octet of each frame: ms to advance), and every answer must encode and decode."""
    clock = [0]
    answers: list[epl.Sdo] = []
    server = SdoServer(node_profile("drive").object_dictionary(), answers.append, node_id=2,
                       clock=lambda: clock[0])
    for f in frames(data):
        if not f:
            continue
        clock[0] += (f[0] % 64) * 1_000_000
        try:
            frame = epl.decode(bytes([0x06, 2, 240, 0x05]) + f[1:])
        except epl.DecodeError:
            continue
        if isinstance(frame, epl.Sdo):
            server.handle(frame)
        server.tick(clock[0])
        for a in answers:
            assert epl.decode(epl.encode(a)) == a
        answers.clear()


HARNESSES: dict[str, Callable[[bytes], None]] = {
    "decode": decode, "cn": cn_receive, "mn": mn_receive, "sdo": sdo_server}
