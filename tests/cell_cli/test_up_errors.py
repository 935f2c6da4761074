"""A cell that cannot start says what to do in one line: a taken port names its holder, a run
folder that cannot be made is an error, not a traceback; nothing is left running."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from eplcell.cell import Cell
from eplcell.preflight import CellStartError
from eplcell.topology import CellOptions
from tests.helpers import free_port


def test_a_taken_zenoh_port_names_its_holder(tmp_path: Path) -> None:
    held = socket.socket()
    held.bind(("127.0.0.1", 0))
    held.listen()
    port = held.getsockname()[1]
    cell = Cell(str(tmp_path), "udp", 2000, appliances=("plant", "cn_drive"),
                options=CellOptions(udp_base="127.0.31.0", zenoh_port=port, score=False))
    try:
        with pytest.raises(CellStartError) as err:
            cell.start()
    finally:
        cell.stop()
        held.close()
    msg = str(err.value)
    assert "\n" not in msg and f"127.0.0.1:{port}/tcp is taken" in msg
    assert f"pid {os.getpid()}" in msg and "plant's zenoh endpoint" in msg
    assert not cell.procs  # nothing was started


def test_a_taken_powerlink_udp_port(tmp_path: Path) -> None:
    held = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    held.bind(("127.0.32.2", 3819))
    cell = Cell(str(tmp_path), "udp", 2000, appliances=("cn_drive",),
                options=CellOptions(udp_base="127.0.32.0", zenoh_port=free_port()))
    try:
        with pytest.raises(CellStartError, match=r"cn_drive's POWERLINK/UDP port "
                                                 r"127\.0\.32\.2:3819/udp is taken"):
            cell.start()
    finally:
        cell.stop()
        held.close()


def test_up_that_cannot_make_its_run_folder_is_one_line(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    r = subprocess.run([sys.executable, "-m", "eplcell", "up", "--transport", "udp",
                        "--duration", "1", "--run-dir", str(blocker / "run")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1, r.stderr
    lines = r.stderr.strip().splitlines()
    assert lines[-1].startswith("Error: the cell cannot start:") and "Traceback" not in r.stderr


def test_up_with_an_unreadable_recording_stops_before_the_cell_starts(tmp_path: Path) -> None:
    """The recording's header is read by `up` itself: no cell starts only for its plant to
    refuse the file."""
    bad = tmp_path / "bad.aedat"
    bad.write_bytes(b"nothing here")
    run = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "eplcell", "up", "--transport", "udp",
                        "--duration", "1", "--run-dir", str(run), "--events-from", str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert "--events-from" in last and "not an AEDAT" in last and "Traceback" not in r.stderr
    assert not (run / "topology.json").exists()  # no cell was started


@pytest.mark.parametrize("args", [
    ["record", "--offline", "--duration", "600", "-o", "{out}.npz"],
    ["up", "--transport", "udp", "--duration", "600", "--report", "{out}.json"],
    ["up", "--duration", "600", "--capture", "{out}.pcap"],
    ["track", "{rec}", "-o", "{tmp}/pos.csv", "--plot", "{out}.png"],
    ["ldsi", "{rec}", "-o", "{out}.npz"],
], ids=["record", "up-report", "up-capture", "track-plot", "ldsi"])
def test_an_output_where_no_folder_can_be_is_refused_before_the_work(tmp_path: Path,
                                                                     args: list[str]) -> None:
    """Checked as the command starts: a write that fails at its end loses the recording, the
    run or the capture (`record` lost a recording so, with a traceback)."""
    rec = tmp_path / "rec.csv"
    rec.write_text("t,x,y,p\n1,2,3,1\n")
    (tmp_path / "a-file").write_text("in the way")
    out = tmp_path / "a-file" / "out"
    argv = [a.format(out=out, rec=rec, tmp=tmp_path) for a in args]
    r = subprocess.run([sys.executable, "-m", "eplcell", *argv], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines()[-1].endswith(
        f"{out.parent}: not a folder"), r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "pos.csv").exists()


def test_an_output_folder_that_is_missing_is_made(tmp_path: Path) -> None:
    """As `eplcell compare` asks of `up`: the report inside a run folder not made yet."""
    from eplcell.commands.output_file import OutputFile

    out = tmp_path / "run" / "sub" / "report.json"
    assert OutputFile().convert(str(out), None, None) == str(out)
    assert out.parent.is_dir() and not out.exists()
