"""`eplcell fault` arguments and what a UDP cell can and cannot take (no cell needed)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from eplcell import faults as F
from eplcell.commands.fault import command


@pytest.fixture
def udp_run(tmp_path: Path) -> Path:
    nodes = {"mn_panel": {"node_id": 240, "udp": "127.0.0.1:3819"},
             "cn_drive": {"node_id": 2, "udp": "127.0.0.1:3821"}}
    (tmp_path / "topology.json").write_text(json.dumps(
        {"transport": "udp", "run_dir": str(tmp_path), "cycle_us": 1000, "nodes": nodes}))
    return tmp_path


def invoke(*args: str):
    return CliRunner().invoke(command, list(args))


def test_link_faults_refused_on_udp_with_the_reason(udp_run: Path) -> None:
    for args in (["loss", "cn_drive", "5"], ["link", "2"], ["delay", "2", "3"]):
        r = invoke(*args, "--run-dir", str(udp_run))
        assert r.exit_code == 2 and "needs a --transport raw cell" in r.output, r.output
    r = invoke("list", "--run-dir", str(udp_run))
    assert r.exit_code == 0
    assert "impair NOT available" in r.output and "stop   available" in r.output
    assert "kill   available" in r.output
    assert not (udp_run / F.FAULTS_LOG).exists()  # nothing was logged as injected


def test_bad_arguments_are_one_line_errors(udp_run: Path, tmp_path: Path) -> None:
    r = invoke("stop", "cn_nothing", "--run-dir", str(udp_run))
    assert r.exit_code == 2 and "no node 'cn_nothing'" in r.output and "cn_drive (2)" in r.output
    r = invoke("impair", "2", "--loss", "150", "--run-dir", str(udp_run))
    assert r.exit_code == 2
    r = invoke("impair", "2", "--reorder", "10", "--run-dir", str(udp_run))
    assert r.exit_code == 2 and "reorder needs a delay" in r.output
    r = invoke("clear", "--run-dir", str(tmp_path / "nowhere"))
    assert r.exit_code == 2 and "no cell at" in r.output
    r = invoke("stop", "2", "--run-dir", str(udp_run))  # no pid file: said so, no traceback
    assert r.exit_code == 2 and "no cn_drive.pid" in r.output


def test_nodes_by_name_or_id(udp_run: Path) -> None:
    run = F.RunCell.load(udp_run)
    assert run.node("2") == run.node("cn_drive") == run.node(2)
    assert run.node(240).name == "mn_panel"
    with pytest.raises(F.FaultError):
        run.node(7)


def test_impairment_checks() -> None:
    with pytest.raises(F.FaultError):
        F.Impairment()
    with pytest.raises(F.FaultError):
        F.Impairment(loss=1, direction="sideways")
    assert "loss 5%" in F.Impairment(loss=5).describe()
