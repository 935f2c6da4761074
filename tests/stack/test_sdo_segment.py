"""SDO over the running segment: `eplcell sdo` → the MN's control socket → SDO client → ASnd
over raw Ethernet → the CN's SDO server on its object dictionary, and back."""
from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from epl.constants import SdoAbortCode
from epl.runtime.control import request
from eplcell.cell import Cell, can_use_netns

from .test_segment import all_operational, wait_for

pytestmark = pytest.mark.skipif(can_use_netns() is not None,
                                reason=f"needs root and ip netns: {can_use_netns()}")


def sdo(run_dir, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "eplcell", "sdo", *args, "--run-dir", run_dir],
                          capture_output=True, text=True, timeout=30)


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    run = tmp_path_factory.mktemp("sdo")
    with Cell(str(run), "raw", 2000) as c:
        wait_for(lambda: all_operational(c), 20, "all nodes OPERATIONAL")
        wait_for(lambda: os.path.exists(c.control_path), 5, "the MN's control socket")
        yield c


@pytest.mark.timeout(60)
def test_expedited_read_and_write_through_the_cli(cell) -> None:
    run = str(cell.run_dir)
    r = sdo(run, "read", "2", "0x1006", "0")
    assert r.returncode == 0, r.stderr
    assert int(r.stdout) == 2000  # the MN configured the CN's cycle length at boot
    assert sdo(run, "read", "1", "0x1008", "0").stdout.strip() == "eplcell cn_camera"
    assert sdo(run, "write", "3", "0x1C0B", "3", "120").returncode == 0
    assert int(sdo(run, "read", "3", "0x1C0B", "3").stdout) == 120
    # SDO in the asynchronous phase leaves the cycle alone (after a host stall: back soon)
    wait_for(lambda: all_operational(cell), 10, "all nodes OPERATIONAL")


@pytest.mark.timeout(60)
def test_segmented_write_and_read_back(cell) -> None:
    data = bytes((i * 7 + 3) & 0xFF for i in range(1000))  # several 256-octet segments
    sock = str(cell.control_path)
    assert request(sock, {"op": "sdo_write", "node": 2, "index": 0x1F50, "sub": 1,
                          "data": data.hex()}) == {"ok": True}
    reply = request(sock, {"op": "sdo_read", "node": 2, "index": 0x1F50, "sub": 1})
    assert bytes.fromhex(reply["data"]) == data


@pytest.mark.timeout(60)
@pytest.mark.parametrize("args, code", [
    (("read", "1", "0x5555", "0", "--type", "u32"), SdoAbortCode.OBJECT_DOES_NOT_EXIST),
    (("read", "1", "0x1018", "9", "--type", "u32"), SdoAbortCode.SUBINDEX_DOES_NOT_EXIST),
    (("write", "3", "0x1018", "1", "5"), SdoAbortCode.READ_ONLY),
    (("write", "2", "0x1F98", "8", "100"), SdoAbortCode.VALUE_TOO_LOW),  # AsyncMTU >= 300
])
def test_aborts_come_back_as_one_line_errors(cell, args, code) -> None:
    r = sdo(str(cell.run_dir), *args)
    assert r.returncode == 1
    assert f"0x{int(code):08X}" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_bad_cli_arguments_exit_nonzero(cell) -> None:
    r = sdo(str(cell.run_dir), "read", "2", "zzz", "0")
    assert r.returncode == 2 and "not a number" in r.stderr
    r = subprocess.run([sys.executable, "-m", "eplcell", "sdo", "read", "2", "0x1006", "0",
                        "--run-dir", "/nonexistent"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 1 and "no running cell" in r.stderr
