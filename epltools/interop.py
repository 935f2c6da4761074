"""Interoperability runs with openPOWERLINK's Linux pcap demos (docs/interop.md):
`python -m epltools.interop mn|cn --opl-bin DIR`.

``mn``: openPOWERLINK's ``demo_mn_console`` (node 240) boots our CN 1 (``bare_node cn``, the
camera's process data) from ``eplcell cdc --target openpowerlink``; ``cn``: our MN (``bare_node
mn --cns 1=any``) boots openPOWERLINK's ``demo_cn_console`` as node 1. Both on a segment of
network namespaces (epltools.netns), the segment captured to ``--capture``; each openPOWERLINK
process gets a private /dev/shm (``unshare -m`` and a tmpfs), as it needs one. openPOWERLINK is
built by the user under /tmp from its own sources (docs/interop.md); nothing of it is here.
At the end: our node's status while the peer still ran (NMT state, PReqs answered or PRes
received) and the NMT states it went through, as JSON; the PRes response times come from
``eplcell latency CAPTURE``.
"""
from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import click


def _oplk(seg, node: int, binary: Path, args: list[str], cwd: Path, seconds: float, log: Path):
    """An openPOWERLINK demo in the node's namespace, private /dev/shm, stdin held open (its
    console loop reads keys; an open pipe that never sends one lets it run)."""
    cmd = (f"mount -t tmpfs tmpfs /dev/shm && cd {shlex.quote(str(cwd))} && exec timeout "
           f"{int(seconds)} {shlex.quote(str(binary))} {' '.join(map(shlex.quote, args))}")
    return seg.popen(node, ["unshare", "-m", "sh", "-c", cmd], stdin=subprocess.PIPE,
                     stdout=log.open("w"), stderr=subprocess.STDOUT)


@click.command()
@click.argument("direction", type=click.Choice(["mn", "cn"]))
@click.option("--opl-bin", type=click.Path(file_okay=False, exists=True), required=True,
              help="openPOWERLINK's bin/linux/x86_64 (demo_mn_console/, demo_cn_console/)")
@click.option("--cycle-us", type=click.IntRange(200, 100_000), default=1000, show_default=True)
@click.option("--duration", type=click.FloatRange(min=2), default=30, show_default=True)
@click.option("--capture", type=click.Path(dir_okay=False), default="interop.pcap",
              show_default=True)
@click.option("--pres-timeout-us", type=click.IntRange(50, 100_000), default=400,
              show_default=True, help="0x1F92 of the MN for CN 1")
@click.option("--rt/--no-rt", default=False, help="our node with SCHED_FIFO (bare_node --rt)")
@click.option("--work-dir", type=click.Path(file_okay=False), default=None,
              help="where the CDC, logs and status go (default: a new temporary folder)")
def command(direction: str, opl_bin: str, cycle_us: int, duration: float, capture: str,
            pres_timeout_us: int, rt: bool, work_dir: str | None) -> None:
    """Run our node against openPOWERLINK's demo MN (mn) or demo CN (cn) on a captured
    segment; print our node's final status."""
    from eplcell.cell import CaptureThread
    from epltools.netns import NODE_IFNAME, Segment

    work = Path(work_dir or tempfile.mkdtemp(prefix="interop-"))
    work.mkdir(parents=True, exist_ok=True)
    bins = Path(opl_bin)
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    py = [sys.executable, "-m", "epltools.bare_node"]
    ours = ["--transport", "raw", "--iface", NODE_IFNAME, "--cycle-us", str(cycle_us),
            "--duration", str(duration + 2), "--status-file", str(work / "ours.status.json")]
    if rt:
        ours.append("--rt")
    with Segment((240, 1), prefix="interop") as seg:
        cap = CaptureThread(seg.capture(), capture)
        cap.start()
        if direction == "mn":
            subprocess.run([sys.executable, "-m", "eplcell", "cdc", "--target", "openpowerlink",
                            "--nodes", "1", "--cycle-us", str(cycle_us), "--pres-timeout-us",
                            str(pres_timeout_us), "-o", str(work / "mnobd.cdc")],
                           check=True, env=env, capture_output=True)
            seg.popen(1, py + ["cn", "--node-id", "1"] + ours, env=env,
                      stdout=(work / "ours.log").open("w"), stderr=subprocess.STDOUT)
            time.sleep(1.5)
            peer = _oplk(seg, 240, bins / "demo_mn_console" / "demo_mn_console",
                         ["-d", NODE_IFNAME, "-c", "mnobd.cdc"], work, duration,
                         work / "openpowerlink.log")
        else:
            peer = _oplk(seg, 1, bins / "demo_cn_console" / "demo_cn_console",
                         ["-n", "1", "-d", NODE_IFNAME], work, duration + 3,
                         work / "openpowerlink.log")
            time.sleep(1.5)
            seg.popen(240, py + ["mn", "--cns", "1=any", "--pres-timeout-us",
                                 str(pres_timeout_us)] + ours, env=env,
                      stdout=(work / "ours.log").open("w"), stderr=subprocess.STDOUT)
        end = time.monotonic() + duration + 6
        status = work / "ours.status.json"
        out: dict = {"error": "no status"}
        while time.monotonic() < end and peer.poll() is None:
            time.sleep(0.2)
            try:  # the last status while the peer still runs (once it stops ours falls back)
                out = json.loads(status.read_text())
            except (OSError, ValueError):
                pass
        time.sleep(1)
        cap.stop()
    log = (work / "ours.log").read_text(errors="replace") if (work / "ours.log").exists() else ""
    reached = re.findall(r"(?:CN 1|MN): \w+ -> (\w+) \(", log)
    out["states_reached"] = list(dict.fromkeys(reached))
    out["capture"] = capture
    out["frames"] = cap.frames
    out["work_dir"] = str(work)
    click.echo(json.dumps(out, indent=1))


if __name__ == "__main__":
    command()
