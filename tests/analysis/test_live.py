"""`eplcell latency --live`: windows of whole cycles through the file mode's analysis. Against a
synthetic capture (no root) the windows add up to the file's figures exactly; against a running
segment (namespaces) the live figures agree with the segment capture's over the same spans."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eplcell.cell import Cell, can_use_netns
from epltools.analysis import analyse
from epltools.analysis.live import LiveWindows, window_json, window_line
from epltools.analysis.synth import cell_timing, write_capture
from epltools.pcap import PcapWriter, read_pcap
from tests.helpers import wait_for


def records(path: Path) -> list[tuple[int, bytes]]:
    with open(path, "rb") as f:
        return [(r.t_ns, bytes(r.data)) for r in read_pcap(f)]


def write(path: Path, recs: list[tuple[int, bytes]]) -> Path:
    with open(path, "wb") as f:
        w = PcapWriter(f)
        for t, d in recs:
            w.write(t, d)
    return path


def test_windows_add_up_to_the_file(tmp_path: Path) -> None:
    tm = cell_timing(3000)  # skipped cycles, missing PRes, NMT changes: the synthetic cell
    write_capture(tmp_path / "seg.pcap", tm)
    recs = records(tmp_path / "seg.pcap")
    windows = LiveWindows("live:test", 1000)
    out = []
    for k, (t, d) in enumerate(recs):
        windows.add(t, d)
        if k % 2500 == 2499:  # about once a second of this cell
            w = windows.cut()
            if w is not None:
                out.append(w)
    assert len(out) >= 8
    # the same frames as one file: every window's frames lie between its SoC bounds
    lo, hi = out[0].start_ns, out[-1].end_ns
    whole = analyse(write(tmp_path / "span.pcap", [r for r in recs if lo <= r[0] < hi]), 1000)
    assert sum(w.report.cycles.cycles for w in out) == whole.cycles.cycles
    for n, node in whole.nodes.items():
        assert sum(w.report.nodes[n].polls for w in out if n in w.report.nodes) == node.polls
        assert sum(w.report.nodes[n].missed_pres for w in out if n in w.report.nodes) == \
            node.missed_pres
        live = np.concatenate([w.report.nodes[n].samples_us for w in out if n in w.report.nodes])
        assert np.array_equal(np.sort(live), np.sort(node.samples_us))
    j = window_json(out[0])
    assert set(whole.to_json()) <= set(j) and j["window"]["start_ns"] == out[0].start_ns
    states: dict[int, str] = {}
    lines = [window_line(w, states) for w in out]
    assert all("cycles" in ln and "CN 1 PRes" in ln for ln in lines)


@pytest.mark.netns
@pytest.mark.timeout(180)
@pytest.mark.skipif(can_use_netns() is not None, reason=f"needs root: {can_use_netns()}")
def test_live_figures_agree_with_the_segment_capture(tmp_path: Path) -> None:
    run = tmp_path / "run"
    with Cell(str(run), "raw", 2000, capture=str(run / "seg.pcap"),
              extra_args={"mn_panel": ["--pres-timeout-us", "1500"]}) as cell:
        wait_for(lambda: all(s and s["state"] == "OPERATIONAL"
                             for s in cell.statuses().values()), 40, "the segment OPERATIONAL")
        r = subprocess.run([sys.executable, "-m", "eplcell", "latency", "--live", "--run-dir",
                            str(run), "--json", "--duration", "6"], capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == 0, r.stderr
    lines = [json.loads(ln) for ln in r.stdout.splitlines()]
    assert len(lines) >= 4, r.stdout
    file_keys = set(analyse(run / "seg.pcap").to_json())
    recs = records(run / "seg.pcap")
    for w in lines:
        assert file_keys <= set(w)
        lo, hi = w["window"]["start_ns"], w["window"]["end_ns"]
        span = analyse(write(tmp_path / "span.pcap", [x for x in recs if lo <= x[0] < hi]),
                       2000).to_json()
        assert w["cycles"] == span["cycles"] and w["skipped_cycles"] == span["skipped_cycles"]
        for n in ("1", "2", "3"):
            a, b = w["nodes"][n], span["nodes"][n]
            assert (a["polls"], a["missed_pres"]) == (b["polls"], b["missed_pres"]), (n, a, b)
            assert a["pres_latency_us"]["p50"] == pytest.approx(b["pres_latency_us"]["p50"],
                                                               abs=1.0)
