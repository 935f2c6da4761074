"""What the cell must do under faults: the four appliances in namespaces, one fault
each, checked against the MN's counters and log, the faults.log and the segment capture.

The cycle is 5 ms with a 1.5 ms PRes timeout: the 2-core machine is shared and at 1 ms the
cell drops CNs by itself under load (docs/bench_faults.md), which would hide what the fault did.
"""
from __future__ import annotations

import time
from pathlib import Path

import pytest

from epltools.analysis.capture import read_capture
from epltools.analysis.link import locate
from epltools.analysis.table import PREQ, PRES, SOC, build
from eplcell import faults as F
from eplcell.faults.analysis import EpisodeFigures, episode_figures
from eplcell.cell import Cell, can_use_netns
from tests.helpers import wait_for

pytestmark = pytest.mark.skipif(can_use_netns() is not None,
                                reason=f"needs root and ip netns: {can_use_netns()}")
CYCLE_US = 5000
MN_ARGS = ["--pres-timeout-us", "1500"]


def cn_view(cell: Cell, n: int) -> dict:
    return cell.statuses()["mn_panel"]["cns"][str(n)]


def operational(cell: Cell, name: str, n: int) -> bool:
    st = cell.statuses()
    return (st[name] or {}).get("state") == "OPERATIONAL" and \
        st["mn_panel"]["cns"][str(n)]["state"] == "OPERATIONAL"


def all_operational(cell: Cell) -> bool:
    st = cell.statuses()
    return all(s is not None and s["state"] == "OPERATIONAL" for s in st.values())


@pytest.fixture
def cell(tmp_path: Path):
    with Cell(str(tmp_path / "run"), "raw", CYCLE_US, capture=str(tmp_path / "run" / "seg.pcap"),
              extra_args={"mn_panel": MN_ARGS}) as c:
        wait_for(lambda: all_operational(c), 20, "all nodes OPERATIONAL")
        yield c


def capture_table(cell: Cell):
    cap = read_capture(cell.capture_path)
    return build(cap, locate(cap))


def check_capture_holds_what_nodes_got(cell: Cell, final: dict) -> None:
    """No frame that reached a node is missing from the capture: each node's receive counter
    is at most what the capture saw going its way (read after the cell has stopped)."""
    tb = capture_table(cell)
    for n in (1, 2, 3):
        assert final["mn_panel"]["cns"][str(n)]["pres_received"] <= \
            int(((tb.mt == PRES) & (tb.src == n)).sum())
    socs = int((tb.mt == SOC).sum())
    for name, n in (("cn_camera", 1), ("cn_drive", 2), ("cn_io", 3)):
        c = final[name]["counters"]
        assert c["soc_received"] <= socs
        assert c["preq_received"] <= int(((tb.mt == PREQ) & (tb.dst == n)).sum())


def before_fault(cell: Cell, n: int) -> tuple[F.RunCell, dict, int]:
    """The run, the MN's view of CN n and the MN's pid before a fault."""
    return F.RunCell.load(cell.run_dir), cn_view(cell, n), cell.procs["mn_panel"].popen.pid


def after_stop(cell: Cell) -> tuple[dict, EpisodeFigures]:
    """Stop the cell; its nodes' final statuses and the one fault's figures from the capture."""
    cell.stop()
    final = cell.statuses()
    (fig,) = episode_figures(cell.capture_path, F.read_log(cell.run_dir), CYCLE_US)
    return final, fig


@pytest.mark.timeout(90)
def test_loss_on_the_drive_link(cell: Cell) -> None:
    run, before, mn_pid = before_fault(cell, 2)
    with F.fault(run, F.FaultSpec("impair", "cn_drive", F.Impairment(loss=5, seed=11))) as rec:
        time.sleep(10)
    ended = [r for r in F.read_log(cell.run_dir) if r["id"] == rec["id"]]
    assert [r["event"] for r in ended] == ["start", "end"]
    relay = ended[1]["relay"]
    # it stays OPERATIONAL or rejoins
    wait_for(lambda: operational(cell, "cn_drive", 2), 20, "CN 2 OPERATIONAL after the loss")
    after = cn_view(cell, 2)
    missed = after["pres_missed"] - before["pres_missed"]
    # every PRes the relay dropped is one the MN missed (it does not get it late either)
    assert missed >= relay["from"]["dropped"] > 0
    assert after["loss_pres_cumulative"] - before["loss_pres_cumulative"] == missed
    if after["lost"] > before["lost"]:
        assert "CN 2 lost: loss of PRes" in cell.procs["mn_panel"].log_path.read_text()
    assert cell.procs["mn_panel"].popen.pid == mn_pid and not cell.failed()
    final, fig = after_stop(cell)
    # 5 % of the PReq (to) and 5 % of the PRes (from) are lost: ~10 % missing at the bridge
    # counts only the PRes side plus the PRes never asked for
    assert fig.preq > 1000
    assert 0.02 < 1 - fig.pres / fig.preq < 0.3
    check_capture_holds_what_nodes_got(cell, final)


@pytest.mark.timeout(90)
def test_camera_cable_pulled_for_2_s(cell: Cell) -> None:
    run, before, mn_pid = before_fault(cell, 1)
    io_before = cn_view(cell, 3)["pres_received"]
    with F.fault(run, F.FaultSpec("link", "cn_camera")):
        wait_for(lambda: cn_view(cell, 1)["lost"] > before["lost"], 2.5, "the MN to drop CN 1")
        time.sleep(2 - 0.1)
    wait_for(lambda: operational(cell, "cn_camera", 1), 20, "CN 1 OPERATIONAL again")
    assert "CN 1 lost: loss of PRes" in cell.procs["mn_panel"].log_path.read_text()
    assert cell.procs["mn_panel"].popen.pid == mn_pid  # rejoined without an MN restart
    assert cell.procs["cn_camera"].popen.poll() is None and not cell.failed()
    assert cn_view(cell, 3)["pres_received"] > io_before + 50  # the others kept cycling
    final, fig = after_stop(cell)
    # loss-of-PRes threshold 96, +8 per miss: dropped on the 12th missed PRes (fewer if the
    # counter was not back at zero from earlier misses)
    assert fig.detected_cycles is not None and 1 <= fig.detected_cycles <= 14
    assert fig.recovered_ms is not None  # it came back after the end
    assert fig.pres <= 2  # nothing from the camera entered the bridge meanwhile
    check_capture_holds_what_nodes_got(cell, final)


@pytest.mark.timeout(90)
@pytest.mark.parametrize("name, n", [("cn_camera", 1), ("cn_io", 3)])
def test_interface_down_for_2_s_every_appliance_lives(cell: Cell, name: str, n: int) -> None:
    """`eplcell fault link NODE --how admin`: the node's own epl0 goes down (the kernel reports
    ENETDOWN on its packet socket) and up again; every appliance lives through it, in the same
    process, and every node is OPERATIONAL again."""
    run, before, mn_pid = before_fault(cell, n)
    pids = {a: p.popen.pid for a, p in cell.procs.items()}
    with F.fault(run, F.FaultSpec("link", name, link_how="admin")):
        wait_for(lambda: cn_view(cell, n)["lost"] > before["lost"], 2.5, f"the MN to drop CN {n}")
        time.sleep(2 - 0.1)
    wait_for(lambda: all_operational(cell) and all(
        c["state"] == "OPERATIONAL" for c in cell.statuses()["mn_panel"]["cns"].values()),
        20, "every node OPERATIONAL again")
    assert not cell.failed() and all(p.popen.poll() is None for p in cell.procs.values())
    assert {a: p.popen.pid for a, p in cell.procs.items()} == pids  # none was restarted
    final, fig = after_stop(cell)
    assert final[name]["transport"]["link_down_events"] >= 1  # seen, counted, lived through
    assert fig.detected_cycles is not None and fig.recovered_ms is not None


@pytest.mark.timeout(90)
def test_drive_killed_and_restarted(cell: Cell) -> None:
    run, before, mn_pid = before_fault(cell, 2)
    old_pid = run.pid("cn_drive")
    rec = F.inject(run, F.FaultSpec("kill", 2))
    wait_for(lambda: cn_view(cell, 2)["lost"] > before["lost"], 10, "the MN to drop CN 2")
    assert not cell.failed()  # killed on purpose: `eplcell up` would not stop the cell
    assert cn_view(cell, 1)["state"] == "OPERATIONAL"
    e = F.end(run, rec["id"])
    assert e["new_pid"] != old_pid and run.pid("cn_drive") == e["new_pid"]
    wait_for(lambda: operational(cell, "cn_drive", 2), 25, "the restarted drive OPERATIONAL")
    assert "CN 2 lost: loss of PRes" in cell.procs["mn_panel"].log_path.read_text()
    assert cell.procs["mn_panel"].popen.pid == mn_pid and not cell.failed()
    _, fig = after_stop(cell)
    assert fig.detected_cycles is not None and 1 <= fig.detected_cycles <= 14
    assert fig.recovered_ms is not None  # it came back after the end
