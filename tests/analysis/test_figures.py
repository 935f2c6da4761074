"""The analysis gives back exactly the timing the capture was synthesised with."""
from __future__ import annotations

import numpy as np
import pytest

from epltools.analysis import analyse, synth
from epltools.analysis.link import LINKTYPE_ETHERNET, LINKTYPE_LINUX_SLL, LINKTYPE_LINUX_SLL2

from .conftest import STATES, UNSOLICITED_NODE, expected, scenario, summary

approx = lambda v: pytest.approx(v, rel=1e-9, abs=1e-6)  # noqa: E731


def check_summary(got: dict, values: np.ndarray) -> None:
    want = summary(values)
    for k in ("n", "p50", "p99", "max", "mean"):
        assert got[k] == approx(want[k]), k


def test_cycle_figures(cell_pcap, timing):
    want = expected(timing)
    j = analyse(cell_pcap).to_json()
    assert j["cycles"] == len(timing.soc_ns)
    assert j["cycle_us"] == approx(want.cycle_us)
    assert j["cycle_source"] == "median SoC period"
    assert j["skipped_cycles"] == want.skipped == 3
    assert j["skip_gaps"] == want.gaps == 2
    check_summary(j["soc_period_us"], want.periods_us)
    check_summary(j["jitter_us"], want.jitter_us)
    check_summary(j["soc_start_deviation_us"], want.start_dev_us)
    check_summary(j["isochronous_us"], want.iso_us)
    check_summary(j["asynchronous_us"], want.async_us)
    check_summary(j["soa_to_asnd_us"], want.soa_to_asnd_us)
    assert j["async_phases_with_asnd"] == len(want.soa_to_asnd_us)
    assert j["duration_s"] > (timing.soa_ns[-1] - timing.soc_ns[0]) * 1e-9 - 1e-9


def test_configured_cycle_changes_the_reference(cell_pcap, timing):
    want = expected(timing, cycle_us=1001.0)
    j = analyse(cell_pcap, cycle_us=1001.0).to_json()
    assert j["cycle_us"] == 1001.0 and j["cycle_source"] == "--cycle-us"
    check_summary(j["jitter_us"], want.jitter_us)


def test_poll_figures(cell_pcap, timing):
    want = expected(timing)
    nodes = analyse(cell_pcap).to_json()["nodes"]
    assert set(nodes) == {str(n) for n in timing.nodes} | {"240"}
    for n in timing.nodes:
        got = nodes[str(n)]
        assert got["polls"] == len(timing.soc_ns)
        assert got["missed_pres"] == want.missed[n] > 0
        assert got["unsolicited_pres"] == want.unsolicited[n]
        check_summary(got["pres_latency_us"], want.latency_us[n])
        assert got["final_state"] == "OPERATIONAL"
    assert nodes[str(UNSOLICITED_NODE)]["unsolicited_pres"] == 1
    assert nodes["240"]["final_state"] == "OPERATIONAL"


def test_nmt_timeline(cell_pcap, timing):
    want = expected(timing)
    j = analyse(cell_pcap).to_json()
    for n, trans in want.transitions.items():
        got = [(e["t_s"], e["state"]) for e in j["nmt_timeline"][str(n)]]
        start = j["start_ns"]
        assert [s for _, s in got] == [s for _, s in trans] == [
            "PRE_OPERATIONAL_2", "READY_TO_OPERATE", "OPERATIONAL"]
        assert [t for t, _ in got] == approx([(t - start) * 1e-9 for t, _ in trans])
    # the NMT commands sent before each step (broadcast: every CN)
    cmds = [(t, fr.command_id.name) for t, fr in timing.asnd if hasattr(fr, "command_id")]
    assert len(cmds) == len(STATES) - 1
    for n in timing.nodes:
        got = [(e["t_s"], e["command"]) for e in j["nmt_commands"][str(n)]]
        assert [c for _, c in got] == [c for _, c in cmds]
        assert [t for t, _ in got] == approx([(t - j["start_ns"]) * 1e-9 for t, _ in cmds])


def test_bad_and_foreign_frames_counted_not_fatal(cell_pcap, timing):
    want = expected(timing)
    j = analyse(cell_pcap).to_json()
    assert j["undecodable_frames"] == want.undecodable
    assert j["other_frames"] == {"EtherType 0x0806": 1}
    n_asnd = len(timing.asnd)
    assert j["frames_by_type"] == {
        "SoC": len(timing.soc_ns), "PReq": timing.preq_ns.size,
        "PRes": want.pres_frames - 1, "SoA": len(timing.soa_ns), "ASnd": n_asnd}
    status = sum(type(fr).__name__ == "StatusResponse" for _, fr in timing.asnd)
    assert j["asnd_by_service"] == {"STATUS_RESPONSE": status, "NMT_COMMAND": n_asnd - status}


@pytest.mark.parametrize("transport,linktype,fmt", [
    ("udp", LINKTYPE_ETHERNET, "pcap"),
    ("eth", LINKTYPE_LINUX_SLL, "pcap"),
    ("udp", LINKTYPE_LINUX_SLL, "pcap"),
    ("udp", LINKTYPE_LINUX_SLL2, "pcap"),
    ("eth", LINKTYPE_ETHERNET, "pcapng"),
    ("udp", LINKTYPE_LINUX_SLL, "pcapng"),
])
def test_same_figures_over_every_transport(tmp_path, cell_pcap, transport, linktype, fmt):
    tm = scenario(1100)
    tm.foreign.clear()  # an Ethernet ARP frame does not fit the other link types
    base = tmp_path / "base.pcap"
    other = tmp_path / f"other.{fmt}"
    synth.write_capture(base, tm)
    synth.write_capture(other, tm, transport=transport, linktype=linktype, fmt=fmt)
    a, b = analyse(base).to_json(), analyse(other).to_json()
    for k in ("file", "format", "linktypes"):
        a.pop(k), b.pop(k)
    assert b == a
    assert b["frames_by_type"]["SoC"] == 1100


def _empty_timing() -> synth.CellTiming:
    z, z2 = np.zeros(0, dtype=np.int64), np.zeros((1, 0), dtype=np.int64)
    return synth.CellTiming((1,), 1_000_000, z, z, z2, z2, z, z2, z)


def test_reduced_cycle_without_soc(tmp_path):
    """PRE_OPERATIONAL_1: SoA and IdentResponse only, no SoC: no cycle, states still there."""
    from epl import frames as F

    tm = _empty_timing()
    t0 = 1_700_000_000_000_000_000
    for k in range(5):
        tm.extra.append((t0 + k * 10**6, 240, F.encode(F.SoA(
            nmt_status=0x1D, requested_service_id=1, requested_service_target=1))))
        tm.asnd.append((t0 + k * 10**6 + 50_000, F.IdentResponse(1, nmt_status=0x1D)))
    path = tmp_path / "po1.pcap"
    synth.write_capture(path, tm)
    j = analyse(path).to_json()
    assert j["cycle_us"] is None and j["cycles"] == 0 and j["jitter_us"]["n"] == 0
    assert j["asnd_by_service"] == {"IDENT_RESPONSE": 5}
    assert j["nodes"]["1"]["final_state"] == j["nodes"]["240"]["final_state"] == (
        "PRE_OPERATIONAL_1")
    assert [e["source"] for e in j["nmt_timeline"]["1"]] == ["IdentResponse"]
    assert "cycle: -" in analyse(path).render()


def test_only_undecodable_frames(tmp_path):
    tm = _empty_timing()
    tm.extra.append((1_700_000_000_000_000_000, 1, bytes([0x0D, 1, 2])))
    tm.extra.append((1_700_000_000_000_001_000, 240,  # NetTime ns beyond 10^9
                     bytes([0x01, 255, 240, 0, 0, 0, 0, 0, 0, 0]) + b"\xff" * 4))
    path = tmp_path / "bad.pcap"
    synth.write_capture(path, tm)
    r = analyse(path)
    assert r.to_json()["undecodable_frames"] == {"MessageType": 1, "SoC.NetTime": 1}
    assert r.powerlink_frames == 0 and "undecodable" in r.render()
