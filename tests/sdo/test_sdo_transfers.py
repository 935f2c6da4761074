"""SDO client ↔ server through an in-memory asynchronous phase: transfers, faults, aborts."""
from __future__ import annotations

import asyncio
import struct
import threading
import time

import pytest
from sdo_loop import CYCLE_NS, Wire, cn_od

from epl.constants import SdoAbortCode as A
from epl.constants import SdoCon
from epl.constants import SdoSegmentation as G
from epl.od import Access, DataType, var
from epl.sdo.client import sdo_read, sdo_write
from epl.sdo.errors import SdoAbortError, SdoConnectionClosed, SdoTimeoutError
from epl.sdo.sequence import SeqState

T = DataType
APP = [
    var(0x2000, "Blob_DOM", T.DOMAIN, Access.RW, b""),
    var(0x2001, "Gain_U16", T.UNSIGNED16, Access.RW, 5, low=1, high=100),
    var(0x2002, "Secret_U32", T.UNSIGNED32, Access.WO, 0),
    var(0x2003, "Fragile_U8", T.UNSIGNED8, Access.RW, 0),
]
BLOB = bytes((i * 7 + 3) & 0xFF for i in range(1024))


def setup(**kw):
    wire = Wire()
    od = cn_od("camera", APP)
    server = wire.server(od, **kw.pop("server", {}))
    client = wire.client(**kw)
    return wire, od, server, client


def commands(wire, **match):
    return [f.command for f in wire.log if f.command is not None
            and all(getattr(f.command, k) == v for k, v in match.items())]


def test_handshake_then_expedited_write_and_read():
    wire, od, server, client = setup()
    f = client.write(1, 0x1006, 0, struct.pack("<I", 2000))
    wire.run(f)
    assert f.result() is None and od.get(0x1006) == 2000
    # the four handshake frames of DS 301 §6.3.2.3, in order
    hs = [(x.src, x.send_con, x.receive_con) for x in wire.log[:4]]
    assert hs == [(240, SdoCon.INITIALIZATION, SdoCon.NO_CONNECTION),
                  (1, SdoCon.INITIALIZATION, SdoCon.INITIALIZATION),
                  (240, SdoCon.CONNECTION_VALID, SdoCon.INITIALIZATION),
                  (1, SdoCon.CONNECTION_VALID, SdoCon.CONNECTION_VALID)]
    assert all(x.command is None for x in wire.log[:4])
    r = client.read(1, 0x1018, 2)
    wire.run(r)
    assert struct.unpack("<I", r.result())[0] == od.get(0x1018, 2)
    assert client.connection_state(1) is SeqState.CONNECTED  # kept for the next transfer
    assert len(commands(wire, segmentation=G.INITIATE)) == 0


def test_segmented_domain_write_and_read_1kB():
    wire, od, server, client = setup()
    f = client.write(1, 0x2000, 0, BLOB)
    wire.run(f)
    f.result()
    assert od.get(0x2000) == BLOB
    init = commands(wire, segmentation=G.INITIATE)
    assert len(init) == 1 and init[0].data_size == 4 + 4 + len(BLOB)  # DataSize, index, data
    assert max(c.segment_size for c in commands(wire)) <= 256
    r = client.read(1, 0x2000, 0)
    wire.run(r)
    assert r.result() == BLOB
    rinit = commands(wire, segmentation=G.INITIATE, response=True)
    assert len(rinit) == 1 and rinit[0].data_size == 4 + len(BLOB)
    assert commands(wire, segmentation=G.COMPLETE, response=True)


def test_larger_segments_from_the_mtu():
    from epl.sdo.command import max_segment_for_mtu
    seg = max_segment_for_mtu(1500)
    wire, od, server, client = setup(max_segment=seg, server={"max_segment": seg})
    f = client.write(1, 0x2000, 0, BLOB)
    wire.run(f)
    assert od.get(0x2000) == BLOB
    assert len(commands(wire, response=False)) == 1  # 1024 + 4 fits one expedited segment


def test_parallel_transfers_to_three_nodes():
    wire = Wire()
    ods = {n: cn_od(n, APP) for n in ("camera", "drive", "io")}
    for od in ods.values():
        wire.server(od)
    client = wire.client()
    futs = [client.write(od.node_id, 0x2000, 0, BLOB[:300 + od.node_id]) for od in ods.values()]
    futs += [client.read(od.node_id, 0x1000, 0) for od in ods.values()]
    wire.run(*futs)
    for od in ods.values():
        assert od.get(0x2000) == BLOB[:300 + od.node_id]
    assert [struct.unpack("<I", f.result())[0] for f in futs[3:]] == \
        [od.get(0x1000) for od in ods.values()]


@pytest.mark.parametrize("initial_seq", [0, 61])
def test_sequence_numbers_wrap(initial_seq):
    # 1 kB read = 5 frames each way: 14 reads run the numbers round 64 more than once
    wire, od, server, client = setup(initial_seq=initial_seq)
    od.set(0x2000, 0, BLOB)
    for _ in range(14):
        r = client.read(1, 0x2000, 0)
        wire.run(r)
        assert r.result() == BLOB
    # the server sends 5 numbered frames per read: its numbers wrap
    served = {f.send_sequence_number for f in wire.log if f.src == 1}
    assert served == set(range(64))
    if initial_seq:  # one numbered frame per read from the client: it wraps from 61
        asked = [f.send_sequence_number for f in wire.log if f.src == 240 and f.command]
        assert asked[:4] == [62, 63, 0, 1]


# --- fault injection --------------------------------------------------------------------

def fault_on(pred, fate):
    done = []

    def fault(n, frame):
        if not done and pred(frame):
            done.append(frame)
            return fate
        return None
    return fault, done


def test_dropped_request_is_retransmitted_after_timeout():
    wire, od, server, client = setup()
    wire.fault, done = fault_on(lambda f: f.command is not None and f.src == 240, "drop")
    f = client.write(1, 0x2001, 0, struct.pack("<H", 42))
    cycles = wire.run(f)
    f.result()
    assert done and od.get(0x2001) == 42
    seq = client._connections[1].seq
    assert seq.counters.retransmissions >= 1 and seq.counters.timeouts >= 1
    assert cycles * CYCLE_NS >= 50_000_000  # waited for the (generous) timeout


def test_dropped_segment_triggers_error_response_and_resend():
    wire, od, server, client = setup()
    od.set(0x2000, 0, BLOB)
    # drop the server's second response segment: the client sees a gap
    wire.fault, done = fault_on(lambda f: f.command is not None and f.src == 1
                                and f.command.segmentation == G.SEGMENT, "drop")
    r = client.read(1, 0x2000, 0)
    cycles = wire.run(r)
    assert r.result() == BLOB and done
    assert client._connections[1].seq.counters.error_responses_sent >= 1
    assert any(f.receive_con == SdoCon.ERROR_RESPONSE for f in wire.log if f.src == 240)
    assert server._peers[240].seq.counters.retransmissions >= 1
    assert cycles * CYCLE_NS < 50_000_000  # recovered by the error response, not a timeout


@pytest.mark.parametrize("segmentation, action", [(G.SEGMENT, "dup"), (G.INITIATE, "hold")],
                         ids=["duplicated segment ignored", "reordered segment recovered"])
def test_duplicated_or_reordered_segment(segmentation, action):
    wire, od, server, client = setup()
    wire.fault, done = fault_on(lambda f: f.command is not None and f.src == 240
                                and f.command.segmentation == segmentation, action)
    f = client.write(1, 0x2000, 0, BLOB)
    wire.run(f)
    f.result()
    assert done and od.get(0x2000) == BLOB
    if action == "dup":
        assert server._peers[240].seq.counters.duplicates == 1


def test_lost_handshake_frames_are_repeated():
    for k in range(4):
        wire, od, server, client = setup()
        wire.fault, done = fault_on(lambda f, k=k: f is not None and wire._n == k, "drop")
        f = client.read(1, 0x1006, 0)
        wire.run(f)
        assert struct.unpack("<I", f.result())[0] == 1000, k


def test_timeout_when_the_server_is_gone():
    wire, od, server, client = setup()
    del wire.endpoints[1]  # nobody answers
    f = client.read(1, 0x1006, 0)
    cycles = wire.run(f)
    with pytest.raises(SdoTimeoutError):
        f.result()
    # 1 try + 3 retries, 50 ms each
    assert 200 <= cycles <= 260
    assert client.connection_state(1) is SeqState.CLOSED


def test_transfer_timeout_while_the_server_stalls():
    wire, od, server, client = setup(transfer_timeout_ns=30_000_000)
    od.on_write(0x2003, 0, lambda *a: None)
    wire.fault = lambda n, f: "drop" if f.src == 1 and f.command is not None else None
    f = client.write(1, 0x2003, 0, b"\x01")
    wire.run(f)
    with pytest.raises(SdoTimeoutError):
        f.result()


def test_server_restart_closes_and_client_reconnects():
    wire, od, server, client = setup()
    wire.run(client.read(1, 0x1006, 0))
    wire.server(od)  # a fresh server: the old connection is unknown to it
    f = client.read(1, 0x1006, 0)
    wire.run(f)
    with pytest.raises(SdoConnectionClosed):
        f.result()
    g = client.read(1, 0x1006, 0)
    wire.run(g)
    assert struct.unpack("<I", g.result())[0] == 1000


def test_queued_transfers_run_in_order_and_cancel():
    wire, od, server, client = setup()
    a = client.write(1, 0x2001, 0, struct.pack("<H", 7))
    b = client.write(1, 0x2001, 0, struct.pack("<H", 8))
    c = client.write(1, 0x2001, 0, struct.pack("<H", 9))
    assert c.cancel()
    wire.run(a, b)
    assert od.get(0x2001) == 8
    assert not client.busy()


def test_asyncio_wrappers():
    wire, od, server, client = setup()
    stop = threading.Event()

    def dll():
        while not stop.is_set():
            wire.step()
            time.sleep(0.0002)

    th = threading.Thread(target=dll, daemon=True)
    th.start()

    async def main():
        await sdo_write(client, 1, 0x2001, 0, struct.pack("<H", 77))
        return await sdo_read(client, 1, 0x2001, 0)

    try:
        assert asyncio.run(asyncio.wait_for(main(), 10)) == struct.pack("<H", 77)
    finally:
        stop.set()
        th.join(5)


# --- every abort code -------------------------------------------------------------------

def aborted(wire, fut) -> int:
    wire.run(fut)
    with pytest.raises(SdoAbortError) as exc:
        fut.result()
    return exc.value.code


def test_abort_codes_from_the_dictionary():
    wire, od, server, client = setup()

    def boom(*_):
        raise RuntimeError("application bug")
    od.on_write(0x2003, 0, boom)
    cases = [
        (client.read(1, 0x2FFF, 0), A.OBJECT_DOES_NOT_EXIST),
        (client.read(1, 0x1018, 9), A.SUBINDEX_DOES_NOT_EXIST),
        (client.write(1, 0x1018, 1, b"\0" * 4), A.READ_ONLY),
        (client.read(1, 0x2002, 0), A.WRITE_ONLY),
        (client.write(1, 0x2001, 0, struct.pack("<H", 101)), A.VALUE_TOO_HIGH),
        (client.write(1, 0x2001, 0, struct.pack("<H", 0)), A.VALUE_TOO_LOW),
        (client.write(1, 0x2001, 0, b"\x01\x02\x03"), A.TYPE_LENGTH_MISMATCH),
        (client.write(1, 0x2003, 0, b"\x01"), A.GENERAL_ERROR),
        # a segmented write to a fixed-size object is refused at its INITIATE
        (client.write(1, 0x1006, 0, BLOB), A.TYPE_LENGTH_MISMATCH),
    ]
    for fut, code in cases:
        assert aborted(wire, fut) == code, code.name
    assert od.get(0x2001) == 5 and od.get(0x2003) == 0
    assert server.counters.aborts_sent == len(cases) and server.counters.hook_errors == 1
    ok = client.write(1, 0x2001, 0, struct.pack("<H", 50))  # the connection survives aborts
    wire.run(ok)
    assert od.get(0x2001) == 50


def raw_client(wire):
    """A bare client-side sequence layer, to send what a correct client never would."""
    from epl.sdo.sequence import SequenceLayer
    got = []
    seq = SequenceLayer(240, 1, wire.sender(240), got.append, lambda e: None, initiator=True)

    class Ep:
        def handle(self, frame):
            seq.receive(frame, wire.clock())

        def tick(self):
            seq.tick(wire.clock())
    wire.endpoints[240] = Ep()
    return seq, got


def test_abort_invalid_command_and_general_error():
    from epl.frames import SdoCommand
    wire, od, server, _ = setup()
    seq, got = raw_client(wire)
    seq.send_command(SdoCommand(5, 0x05, payload=b"NMT_CycleLen_U32"), wire.clock())  # ByName
    seq.send_command(SdoCommand(6, 0x01, segmentation=G.SEGMENT, payload=b"xx"), wire.clock())
    seq.send_command(SdoCommand(7, 0x01, payload=b"\x06"), wire.clock())  # no index
    wire.settle(60)
    codes = {c.transaction_id: struct.unpack("<I", c.payload)[0] for c in got if c.abort}
    assert codes == {5: A.COMMAND_INVALID, 6: A.COMMAND_INVALID, 7: A.GENERAL_ERROR}
    assert all(c.response for c in got)


def test_abort_protocol_timed_out_when_segments_stop():
    from epl.sdo.command import write_request
    wire, od, server, _ = setup()
    seq, got = raw_client(wire)
    first = write_request(9, 0x2000, 0, BLOB)[0]  # the INITIATE only, then silence
    seq.send_command(first, wire.clock())
    wire.settle(400)
    aborts = [c for c in got if c.abort]
    assert len(aborts) == 1 and aborts[0].transaction_id == 9
    assert struct.unpack("<I", aborts[0].payload)[0] == A.PROTOCOL_TIMED_OUT
    assert od.get(0x2000) == b"" and server.counters.transfer_timeouts == 1


def test_client_abort_is_honoured_by_the_server():
    from epl.sdo.command import abort, write_request
    wire, od, server, _ = setup()
    seq, got = raw_client(wire)
    cmds = write_request(3, 0x2000, 0, BLOB)
    seq.send_command(cmds[0], wire.clock())
    seq.send_command(abort(3, 0x01, A.GENERAL_ERROR, response=False), wire.clock())
    for c in cmds[1:]:
        seq.send_command(c, wire.clock())
    wire.settle(80)
    assert od.get(0x2000) == b""
    assert server.counters.aborts_received == 1
    assert not [c for c in got if c.abort]  # the aborted transfer's segments are dropped
    assert not [c for c in got if c.response]


def test_frames_for_other_nodes_are_ignored():
    wire, od, server, client = setup()
    from epl.frames import Sdo
    server.handle(Sdo(dst=2, src=240))
    client.handle(Sdo(dst=17, src=1))
    assert server.counters.frames_ignored == 1 and client.counters.frames_ignored == 1
    with pytest.raises(ValueError):
        client.read(240, 0x1000, 0)
