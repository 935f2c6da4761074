"""A small real cell for the HMI tests and docs, an :class:`eplcell.cell.Cell`: plant + the
three CN appliances + the panel (with its HMI) as separate processes; as root in network
namespaces (raw Ethernet), else POWERLINK/UDP on 127.0.14.0 (the HMI tests' own base). Either way
the browser reaches the HMI at the host address `eplcell up` prints (127.0.0.1, a free port,
through the forwarder to the panel's UNIX socket). ``python -m tests.hmi.cell RUN_DIR
[SECONDS]`` runs one by hand (prints the HMI URL and token), e.g. for the screenshot and the
cycle measurements (HMI_FRAMES=1: with the frame camera and the vision PC; HMI_OFF=1: no HMI;
HMI_UDP=1: loopback even as root).
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from eplcell.cell import Cell, can_use_netns
from eplcell.topology import CellOptions
from tests.helpers import free_port, read_json, wait_for

UDP_BASE = "127.0.14.0"
CYCLE_US = 2000  # the shared 2-core host: 2 ms keeps the grid (as the camera's cell test)
PRES_TIMEOUT_US = 1500


class HmiCell(Cell):
    """``with HmiCell(run_dir) as cell:``; every process is stopped on exit. The operator's
    acknowledgement is left to the test (the page has the button)."""

    def __init__(self, run: Path, *, frames: bool = False, hmi: bool = True,
                 transport: str | None = None) -> None:
        opts = CellOptions(seed=3, udp_base=UDP_BASE, zenoh_port=free_port(),
                           modbus_port=free_port(), hmi_port=free_port() if hmi else None,
                           operator_ack=False, score=False)
        names = ("plant", "cn_camera", "cn_drive", "cn_io", "mn_panel")
        transport = transport or ("raw" if can_use_netns() is None else "udp")
        # no --rt: the browser shares the two cores, and SCHED_FIFO nodes spinning to each SoC
        # would starve it (a user's browser runs on another machine)
        super().__init__(str(run), transport, CYCLE_US, options=opts,
                         appliances=names + (("vision_pc",) if frames else ()),
                         extra_args={"plant": [] if frames else ["--no-frames"],
                                     "mn_panel": ["--pres-timeout-us", str(PRES_TIMEOUT_US)]})

    @property
    def url(self) -> str:
        """The HMI at the host address `eplcell up` prints."""
        return self.hmi.url

    @property
    def token(self) -> str:
        return self.folder.hmi_token.read_text().strip()

    @property
    def sock(self) -> Path:
        return self.control_path

    def wait_operational(self, timeout: float = 90.0) -> None:
        st = self.folder.status_file("mn_panel")
        wait_for(lambda: (s := read_json(st)).get("state") == "OPERATIONAL"
                 and all(c["state"] == "OPERATIONAL" for c in s["cns"].values()), timeout,
                 "the MN and its three CNs OPERATIONAL", step=0.1)

    def alive(self) -> dict[str, int | None]:
        return {n: p.popen.poll() for n, p in self.procs.items()}


if __name__ == "__main__":
    run = Path(sys.argv[1])
    secs = float(sys.argv[2]) if len(sys.argv) > 2 else 60.0
    with HmiCell(run, frames=os.environ.get("HMI_FRAMES") == "1",
                 hmi=os.environ.get("HMI_OFF") != "1",
                 transport="udp" if os.environ.get("HMI_UDP") == "1" else None) as cell:
        cell.wait_operational()
        print(f"HMI {cell.url if cell.hmi else '-'}  token "
              f"{cell.token if cell.hmi else '-'}", flush=True)
        try:
            time.sleep(secs)
        except KeyboardInterrupt:
            pass
