"""The link relay of an ``impair`` fault: its own process, ``python -m eplcell.faults.relay
CONFIG.json``.

It reads the frames diverted from a node's link (see :mod:`eplcell.faults.kinds`), applies the
:class:`~eplcell.faults.kinds.Impairment` and puts them back on the same devices with
``skb->protocol`` = :data:`BYPASS_PROTOCOL`, so they are not diverted again. Its counters go to a
JSON file every 0.5 s (``ready`` once its sockets are open).
"""
from __future__ import annotations

import contextlib
import heapq
import json
import os
import random
import select
import signal
import socket
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from epl.clock import mono_ns, now_ns

from eplcell.faults.kinds import Impairment

#: skb->protocol of the frames the relay puts back (IEEE local experimental 1): not diverted
BYPASS_PROTOCOL = 0x88B5
ETH_P_ALL = 0x0003
PACKET_OUTGOING = 4
ETH_HEADER_LEN = 14
#: SCHED_FIFO priority of the link relay: below the nodes' --rt 80, so a node's own cycle is
#: never delayed by a fault's relay; above every normal process
RELAY_RT_PRIORITY = 50


@dataclass
class DirectionCounters:
    seen: int = 0
    passed: int = 0  # frames put back on the link (duplicates included)
    dropped: int = 0
    corrupted: int = 0
    duplicated: int = 0
    reordered: int = 0
    delayed: int = 0


@dataclass
class _Path:
    name: str
    rx: socket.socket
    tx: socket.socket
    counters: DirectionCounters = field(default_factory=DirectionCounters)


def _packet_socket(netns: str, ifname: str, proto: int) -> socket.socket:
    from epltools.netns import NETNS_DIR, enter_netns

    with enter_netns(os.path.join(NETNS_DIR, netns)):
        s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(proto))
        s.bind((ifname, proto))
    s.setblocking(False)
    with contextlib.suppress(OSError):
        s.setsockopt(socket.SOL_SOCKET, 33, 8 << 20)  # SO_RCVBUFFORCE
    return s


class Relay:
    """Applies one :class:`Impairment` to the frames diverted from a node's link."""

    def __init__(self, cfg: dict[str, Any]) -> None:
        self.cfg = cfg
        self.imp = Impairment(**cfg["impairment"])
        self.rng = random.Random(self.imp.seed)
        fns = cfg["fault_netns"]
        self.paths = [
            _Path("from", _packet_socket(fns, cfg["from_if"], ETH_P_ALL),
                  _packet_socket(cfg["node_netns"], cfg["node_if"], BYPASS_PROTOCOL)),
            _Path("to", _packet_socket(fns, cfg["to_if"], ETH_P_ALL),
                  _packet_socket(cfg["bridge_netns"], cfg["port"], BYPASS_PROTOCOL)),
        ]
        self.send_errors = 0
        self._heap: list[tuple[int, int, int, bytes]] = []
        self._seq = 0
        self._stop = False
        self._buf = bytearray(2048)

    def run(self) -> None:
        signal.signal(signal.SIGTERM, self._on_term)
        signal.signal(signal.SIGINT, self._on_term)
        self.write_counters(ready=True)
        by_fd = {p.rx.fileno(): i for i, p in enumerate(self.paths)}
        fds = list(by_fd)
        next_write = mono_ns() + 500_000_000
        watched = os.path.join("/run/netns", self.cfg["bridge_netns"])
        while not self._stop:
            now = mono_ns()
            timeout = 0.2 if not self._heap else max(0.0, (self._heap[0][0] - now) / 1e9)
            try:
                readable = select.select(fds, (), (), timeout)[0]
            except InterruptedError:
                continue
            for fd in readable:
                self._drain(by_fd[fd])
            self._send_due(mono_ns())
            if mono_ns() >= next_write:
                next_write += 500_000_000
                self.write_counters(ready=True)
                if not os.path.exists(watched):  # the cell is gone
                    break
        for _, _, i, frame in sorted(self._heap):  # what is still delayed leaves now
            self._send(i, frame)
        self._heap.clear()
        self.write_counters(ready=False, exited=True)

    def _on_term(self, *_: Any) -> None:
        self._stop = True

    def _drain(self, i: int) -> None:
        p = self.paths[i]
        imp, rnd = self.imp, self.rng.random
        while True:
            try:
                n, addr = p.rx.recvfrom_into(self._buf)
            except (BlockingIOError, InterruptedError):
                return
            if addr[2] == PACKET_OUTGOING:
                continue
            c = p.counters
            c.seen += 1
            if imp.loss and rnd() * 100 < imp.loss:
                c.dropped += 1
                continue
            frame = bytearray(self._buf[:n])
            if imp.corrupt and rnd() * 100 < imp.corrupt and n > ETH_HEADER_LEN:
                bit = self.rng.randrange((n - ETH_HEADER_LEN) * 8)
                frame[ETH_HEADER_LEN + bit // 8] ^= 1 << (bit % 8)
                c.corrupted += 1
            copies = 2 if imp.duplicate and rnd() * 100 < imp.duplicate else 1
            c.duplicated += copies - 1
            for _ in range(copies):
                delay_ms = imp.delay_ms
                if imp.jitter_ms:
                    delay_ms = max(0.0, delay_ms + self.rng.uniform(-imp.jitter_ms, imp.jitter_ms))
                if imp.reorder and rnd() * 100 < imp.reorder:
                    delay_ms = 0.0
                    c.reordered += 1
                if delay_ms <= 0:
                    self._send(i, bytes(frame))
                else:
                    c.delayed += 1
                    self._seq += 1
                    heapq.heappush(self._heap, (mono_ns() + int(delay_ms * 1e6), self._seq, i,
                                                bytes(frame)))

    def _send_due(self, now: int) -> None:
        heap = self._heap
        while heap and heap[0][0] <= now:
            _, _, i, frame = heapq.heappop(heap)
            self._send(i, frame)

    def _send(self, i: int, frame: bytes) -> None:
        p = self.paths[i]
        try:
            p.tx.send(frame)
            p.counters.passed += 1
        except OSError:  # e.g. the node's link is also down (ENETDOWN): lost, as on a wire
            self.send_errors += 1

    def write_counters(self, **extra: Any) -> None:
        data = {p.name: asdict(p.counters) for p in self.paths}
        data.update(send_errors=self.send_errors, t_ns=now_ns(), **extra)
        path = self.cfg["counters"]
        with open(path + ".tmp", "w") as f:
            json.dump(data, f)
        os.replace(path + ".tmp", path)


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m eplcell.faults.relay CONFIG.json", file=sys.stderr)
        return 2
    with contextlib.suppress(Exception):
        from epl.runtime.realtime import set_timer_slack

        set_timer_slack(1)
    # the relay stands in for a cable: it must not add the host's scheduling jitter (a late SoC
    # beyond LossOfSocTolerance counts as lost); without RT rights it runs as it is
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RELAY_RT_PRIORITY))
    Relay(json.loads(Path(argv[0]).read_text())).run()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

