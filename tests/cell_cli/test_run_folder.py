"""A run folder used a second time: the earlier run's status files are gone before the new run
starts (they were read as the new run's), and a folder a running cell still uses is refused."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest
from click.testing import CliRunner

from eplcell.commands.up import command as up
from eplcell.run_folder import RunFolder, RunFolderError


def _earlier_run(folder: RunFolder, pid: int, appliance_pid: int | None = None) -> None:
    """What a run (of process ``pid``) leaves: topology, pid, status and app files, a log."""
    folder.write_topology({"transport": "udp", "run_dir": str(folder.path)})
    (folder.path / "cell.pid").write_text(f"{pid}\n")
    folder.started("cn_io", ["true"], None, appliance_pid or _dead_pid())
    folder.app_file("cn_io").write_text(json.dumps({"relay": {"state": "RUN"}}))
    folder.status_file("cn_io").write_text(json.dumps({"state": "OPERATIONAL"}))
    (folder.path / "report.json").write_text("{}")
    folder.log("cn_io").write_text("earlier run\n")
    (folder.path / "hmi.token").write_text("tok\n")


def _dead_pid() -> int:
    p = subprocess.Popen(["true"])
    p.wait()
    return p.pid


def test_a_new_run_removes_what_the_earlier_one_left_but_its_logs(tmp_path) -> None:
    folder = RunFolder(tmp_path)
    _earlier_run(folder, _dead_pid())
    gone = folder.begin()
    assert {"cn_io.app.json", "cn_io.status.json", "cn_io.pid", "cn_io.argv.json",
            "topology.json", "report.json", "cell.pid"} <= set(gone)
    assert (tmp_path / "cell.pid").read_text() == f"{os.getpid()}\n"  # the run is ours now
    assert folder.app_status("cn_io") is None  # the old closed relay is not read as this run's
    assert folder.status("cn_io") is None
    assert folder.log("cn_io").read_text() == "earlier run\n"  # logs are appended to
    assert (tmp_path / "hmi.token").exists()  # a bookmarked HMI address keeps working


def test_a_folder_that_was_never_a_run_folder_is_left_as_it_is(tmp_path) -> None:
    (tmp_path / "notes.pid").write_text("1\n")
    (tmp_path / "x.status.json").write_text("{}")
    assert RunFolder(tmp_path).begin() == []
    assert (tmp_path / "notes.pid").exists() and (tmp_path / "x.status.json").exists()
    assert (tmp_path / "cell.pid").exists()  # but it is this run's folder now


def test_appliances_a_killed_run_left_do_not_hold_the_folder(tmp_path) -> None:
    """Only the cell's own process does: a killed run's namespaces, and what still runs in
    them, go as the next run starts (epltools.netns.cleanup_stale)."""
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        folder = RunFolder(tmp_path)
        _earlier_run(folder, _dead_pid(), appliance_pid=p.pid)
        assert "cn_io.pid" in folder.begin()
    finally:
        p.kill()
        p.wait()


def test_the_same_process_may_run_in_its_folder_again(tmp_path) -> None:
    folder = RunFolder(tmp_path)
    folder.begin()
    folder.write_topology({"transport": "udp"})
    assert "topology.json" in folder.begin()


@pytest.mark.timeout(20)
def test_a_folder_a_running_cell_uses_is_refused(tmp_path) -> None:
    folder = RunFolder(tmp_path)
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        _earlier_run(folder, p.pid)
        with pytest.raises(RunFolderError, match=f"in use by the cell of pid {p.pid}"):
            folder.begin()
        assert folder.app_status("cn_io") == {"relay": {"state": "RUN"}}  # nothing removed
        result = CliRunner().invoke(up, ["--transport", "udp", "--duration", "1",
                                         "--cycle-us", "1000", "--run-dir", str(tmp_path)])
        assert result.exit_code != 0
        assert result.output.strip().splitlines() == [
            f"Error: the cell cannot start: {tmp_path} is in use by the cell of pid {p.pid} "
            "(stop that cell, or give --run-dir another folder)"]
    finally:
        p.kill()
        p.wait()


def test_a_pid_that_a_later_process_got_is_not_a_running_cell(tmp_path) -> None:
    """A pid file older than the process with that number (the number was reused)."""
    folder = RunFolder(tmp_path)
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        _earlier_run(folder, p.pid)
        past = time.time() - 3600 * 24 * 365
        os.utime(tmp_path / "cell.pid", (past, past))
        assert "cell.pid" in folder.begin()
    finally:
        p.kill()
        p.wait()
