"""The compose cell's capture: every POWERLINK frame on one interface into a pcap in /data.

Run in the MN's network namespace (compose ``network_mode: "service:mn_panel"``) it sees the
whole cycle: the MN's own SoC, PReq and SoA as they leave and every PRes and ASnd as it
arrives, each stamped by the kernel (CLOCK_REALTIME ns, the times the MN saw). On a port of its
own on the bridge network it would miss every PReq: the bridge forwards a unicast frame only to
the port of its destination MAC once learned (docs/compose.md has what each placement sees).

The pcap is flushed every second and closed on SIGTERM, at the end of --duration or when the
interface goes away (the MN's container stopped), and it is given to the owner of the folder it
is in, so a user's ./captures stays theirs. Frames with the interface's own source MAC that come
*in* are dropped: a bridge port in hairpin mode (Docker sets it when the daemon runs with
--userland-proxy=false) sends the MN's multicast frames back to it, and they would appear twice. A status file (role "capture") feeds the health check.
"""
from __future__ import annotations

import json
import logging
import os
import signal
import sys
import time
from collections import Counter

import click

from epl.clock import mono_ns
from epl.constants import ETH_HEADER_LEN, MessageType
from epltools.pcap import PcapWriter
from epl.transport.raw import RawCapture

log = logging.getLogger("eplcell.capture")
_NAMES = {int(m): m.name.replace("SOC", "SoC").replace("PREQ", "PReq").replace("PRES", "PRes")
          .replace("SOA", "SoA").replace("ASND", "ASnd") for m in MessageType}


def _write_status(path: str | None, data: dict) -> None:
    if not path:
        return
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(data, f)
    os.replace(tmp, path)


def _iface_mac(iface: str) -> bytes:
    try:
        return bytes.fromhex(open(f"/sys/class/net/{iface}/address").read().strip().replace(":", ""))
    except OSError:
        return b""


def _give_to_folder_owner(path: str) -> None:
    st = os.stat(os.path.dirname(os.path.abspath(path)))
    try:
        os.chown(path, st.st_uid, st.st_gid)
    except PermissionError:  # no CAP_CHOWN: the file stays root's
        log.warning("cannot give %s to uid %d (no CAP_CHOWN)", path, st.st_uid)


@click.command()
@click.option("--iface", default=lambda: os.environ.get("EPLCELL_IFACE", "eth0"),
              show_default="$EPLCELL_IFACE or eth0")
@click.option("--output", type=click.Path(dir_okay=False),
              default=lambda: os.path.join(os.environ.get("EPLCELL_DATA", "/data"),
                                           os.environ.get("EPLCELL_CAPTURE") or "cell.pcap"),
              show_default="$EPLCELL_DATA/$EPLCELL_CAPTURE")
@click.option("--duration", type=click.FloatRange(min=0.1),
              default=lambda: os.environ.get("EPLCELL_DURATION") or None,
              help="seconds (default $EPLCELL_DURATION, else until SIGTERM)")
@click.option("--status-file", type=click.Path(dir_okay=False), default=None)
@click.option("--report-s", type=click.FloatRange(min=0.5), default=5.0,
              help="seconds between two log lines")
def main(iface: str, output: str, duration: float | None, status_file: str | None,
         report_s: float) -> None:
    """Capture the POWERLINK frames on IFACE into OUTPUT (pcap, ns kernel timestamps)."""
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    stop = {"flag": False}

    def _sig(*_: object) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGTERM, _sig)
    signal.signal(signal.SIGINT, _sig)
    try:
        cap = RawCapture(iface)
    except OSError as exc:
        raise click.UsageError(f"cannot capture on {iface!r}: {exc}") from None
    end = mono_ns() + int(duration * 1e9) if duration else None
    kinds: Counter[str] = Counter()
    own_mac = _iface_mac(iface)
    reflected = 0
    with cap, open(output, "wb") as f:
        _give_to_folder_owner(output)
        w = PcapWriter(f)
        log.info("capturing POWERLINK on %s into %s", iface, output)
        next_flush = next_report = time.monotonic()
        reason = "stopped"
        while not stop["flag"] and (end is None or mono_ns() < end):
            try:
                rec = cap.recv(0.1)
                while rec is not None:
                    if not rec.outgoing and rec.data[6:12] == own_mac:
                        reflected += 1  # our own frame sent back by a hairpin bridge port
                        rec = cap.recv(0)
                        continue
                    w.write(rec.t_ns, rec.data)
                    if len(rec.data) > ETH_HEADER_LEN:
                        kinds[_NAMES.get(rec.data[ETH_HEADER_LEN] & 0x7F, "other")] += 1
                    rec = cap.recv(0)
            except OSError as exc:  # the interface went away with the MN's container
                reason = f"interface gone ({exc.strerror or exc})"
                break
            now = time.monotonic()
            if now >= next_flush:
                f.flush()
                next_flush = now + 1
                _write_status(status_file, {"role": "capture", "frames": w.count,
                                            "kinds": dict(kinds), "output": output})
            if now >= next_report:
                next_report = now + report_s
                log.info("%d frames (%s) -> %s", w.count,
                         " ".join(f"{k} {v}" for k, v in sorted(kinds.items())) or "none yet",
                         output)
        f.flush()
    _write_status(status_file, {"role": "capture", "frames": w.count, "kinds": dict(kinds),
                                "output": output})
    log.info("%s: %d frames written to %s", reason, w.count, output)
    if reflected:
        log.info("dropped %d of the MN's own frames reflected by the bridge (hairpin mode, as "
                 "Docker sets with --userland-proxy=false)", reflected)


if __name__ == "__main__":
    main()
