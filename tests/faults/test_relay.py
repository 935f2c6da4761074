"""The link impairment on a two-node segment (no appliances): netem semantics, both directions,
and nothing left behind."""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from epltools.netns import Segment, netns_unavailable_reason
from epl.transport.raw import RawTransport
from eplcell import faults as F

pytestmark = pytest.mark.skipif(netns_unavailable_reason() is not None,
                                reason=f"needs root and ip netns: {netns_unavailable_reason()}")

N_FRAMES = 400


@pytest.fixture
def seg_run(tmp_path: Path):
    """A 240 + 2 segment and a run folder describing it, as `eplcell up` writes one."""
    with Segment((240, 2), prefix="eplfault") as seg:
        topo = {"transport": "raw", "run_dir": str(tmp_path), "cycle_us": 1000,
                "bridge_netns": seg.bridge_netns,
                "nodes": {"mn": {"node_id": 240, "netns": seg.netns_name(240)},
                          "cn_drive": {"node_id": 2, "netns": seg.netns_name(2)}}}
        (tmp_path / "topology.json").write_text(json.dumps(topo))
        with seg.inside(240):
            a = RawTransport("epl0", 240)
        with seg.inside(2):
            b = RawTransport("epl0", 2)
        try:
            yield seg, F.RunCell.load(tmp_path), a, b
        finally:
            F.clear_run(tmp_path)
            a.close()
            b.close()


def _frame(dst: int, src: int, i: int) -> bytes:
    return bytes([0x06, dst, src, 0x42]) + i.to_bytes(4, "big") + bytes(30)


def _exchange(tx: RawTransport, rx: RawTransport, n: int = N_FRAMES) -> list[bytes]:
    got = []
    for i in range(n):
        tx.send(_frame(rx.node_id, tx.node_id, i), rx.node_id)
        r = rx.recv(0.002)
        while r is not None:
            got.append(r.tobytes())
            r = rx.recv(0)
    r = rx.recv(0.3)
    while r is not None:
        got.append(r.tobytes())
        r = rx.recv(0.05)
    return got


def _seq(frame: bytes) -> int:
    return int.from_bytes(frame[4:8], "big")


@pytest.mark.timeout(60)
def test_loss_both_directions_and_clean_removal(seg_run) -> None:
    seg, run, mn, cn = seg_run
    assert len(_exchange(mn, cn)) == N_FRAMES  # the link is clean before
    rec = F.inject(run, F.FaultSpec("impair", "2", F.Impairment(loss=20, seed=7)))
    to_node = _exchange(mn, cn)
    from_node = _exchange(cn, mn)
    e = F.end(run, rec["id"])
    # independent losses of 20 %: 400 frames give 80 ± 8 (1 sigma)
    assert 40 < N_FRAMES - len(to_node) < 130
    assert 40 < N_FRAMES - len(from_node) < 130
    # what the relay says it dropped is what did not arrive (frames counted once by their
    # sequence number; one frame may race the filters' installation at the fault's start)
    missing_to = N_FRAMES - len(set(map(_seq, to_node)))
    missing_from = N_FRAMES - len(set(map(_seq, from_node)))
    assert 0 <= e["relay"]["to"]["dropped"] - missing_to <= 1, (e["relay"], missing_to)
    assert 0 <= e["relay"]["from"]["dropped"] - missing_from <= 1, (e["relay"], missing_from)
    assert sorted(map(_seq, to_node)) == list(map(_seq, to_node))  # no reordering
    # removed: full delivery again, no filters, no fault namespace
    assert len(_exchange(mn, cn)) == N_FRAMES
    assert not any(n.startswith(run.fault_netns_prefix + "-f") for n in os.listdir("/run/netns"))
    log = F.read_log(run.run_dir)
    assert [r["event"] for r in log] == ["start", "end"]
    assert log[0]["t_ns"] < log[1]["t_ns"] and log[0]["params"]["loss"] == 20


@pytest.mark.timeout(60)
def test_corrupt_duplicate_reorder(seg_run) -> None:
    seg, run, mn, cn = seg_run
    with F.fault(run, F.FaultSpec("impair", "cn_drive",
                                  F.Impairment(corrupt=100, direction="to", seed=1))):
        got = _exchange(mn, cn, 50)
    assert len(got) == 50
    # one bit flipped in the POWERLINK part of each frame (the codec sees it; the NIC does not)
    flips = [sum(bin(x ^ y).count("1") for x, y in zip(g, _frame(2, 240, k).ljust(len(g), b"\0")))
             for k, g in enumerate(got)]
    assert flips == [1] * 50
    with F.fault(run, F.FaultSpec("impair", 2, F.Impairment(duplicate=100, direction="to"))):
        got = _exchange(mn, cn, 50)
    assert len(got) == 100
    with F.fault(run, F.FaultSpec("impair", 2, F.Impairment(delay_ms=5, reorder=50, seed=3,
                                                              direction="to"))):
        got = _exchange(mn, cn, 200)
    seqs = list(map(_seq, got))
    assert sorted(seqs) == list(range(200))  # none lost
    assert seqs != sorted(seqs)  # some overtook the delayed ones
    with F.fault(run, F.FaultSpec("impair", 2, F.Impairment(loss=100, direction="from"))):
        assert _exchange(cn, mn, 20) == []
        assert len(_exchange(mn, cn, 20)) == 20  # the other direction is untouched


@pytest.mark.timeout(60)
def test_link_down_and_conflicts(seg_run) -> None:
    seg, run, mn, cn = seg_run
    with F.fault(run, F.FaultSpec("link", "cn_drive", link_how="carrier")):
        assert _exchange(mn, cn, 20) == []
        with pytest.raises(F.FaultError, match="already has a link fault"):
            F.inject(run, F.FaultSpec("link", 2))
    assert len(_exchange(mn, cn, 20)) == 20
    with F.fault(run, F.FaultSpec("link", "cn_drive", link_how="admin")):
        out = subprocess.run(["ip", "-n", seg.netns_name(2), "-o", "link", "show", "epl0"],
                             capture_output=True, text=True).stdout
        assert "state DOWN" in out
    with seg.inside(2):
        fresh = RawTransport("epl0", 2)
    try:
        assert len(_exchange(mn, fresh, 20)) == 20
    finally:
        fresh.close()
    assert F.active_faults(run) == []


@pytest.mark.timeout(30)
def test_node_transport_survives_admin_link_down(seg_run) -> None:
    """Found by the fault campaign: ENETDOWN from the node's own downed interface used to be
    raised and ended the node process; now it is counted and the node carries on."""
    seg, run, mn, cn = seg_run
    with F.fault(run, F.FaultSpec("link", "cn_drive", link_how="admin")):
        assert cn.recv(0.05) is None
        cn.send(_frame(240, 2, 0), 240)
        assert cn.counters.link_down_events >= 1
    assert len(_exchange(mn, cn, 20)) == 20
