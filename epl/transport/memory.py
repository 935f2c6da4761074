"""An in-process segment for unit tests: a hub with several attached transports.

The hub behaves like the bridge of a real segment: a unicast frame reaches the node it names, a
group frame reaches every other attached node that joined the group (broadcast reaches all), and
a node never hears itself. Each attached transport has an eventfd as its ``fileno``, so event
loops wait on it exactly as on a socket, and a receive stamp (``now_ns`` at delivery) standing in
for the kernel's.

Fault injection, in the spirit of pymodbus' in-process transport: :class:`Fault` rules, checked in
order per receiver, drop, corrupt (any function of the bytes, e.g. truncation) or delay the frames
their predicate matches. Delayed frames are delivered by one hub thread, started on first use.
"""
from __future__ import annotations

import enum
import heapq
import itertools
import os
import threading
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from epl.clock import mono_ns, now_ns
from epl.transport.base import (ALL_GROUPS, MAX_FRAME, MIN_FRAME, Destination, Group,
    Received, Transport)


class FaultAction(enum.Enum):
    DROP = "drop"
    CORRUPT = "corrupt"
    DELAY = "delay"
    DUPLICATE = "duplicate"  # delivered now, and once more delay_s later


@dataclass(frozen=True, slots=True)
class FaultContext:
    """What a fault predicate sees: one frame on its way from `src` to `receiver`."""

    frame: bytes
    src: int
    dst: Destination
    receiver: int


@dataclass(frozen=True)
class Fault:
    """Drop, corrupt or delay the frames `match` selects; at most `limit` times (None: always)."""

    action: FaultAction
    match: Callable[[FaultContext], bool] = lambda ctx: True
    #: CORRUPT: new bytes from old (may shorten, lengthen or flip)
    corrupt: Callable[[bytes], bytes] | None = None
    #: DELAY: seconds
    delay_s: float = 0.0
    limit: int | None = None

    def __post_init__(self) -> None:
        if self.action is FaultAction.CORRUPT and self.corrupt is None:
            raise ValueError("a CORRUPT fault needs a corrupt function")
        if self.action in (FaultAction.DELAY, FaultAction.DUPLICATE) and self.delay_s <= 0:
            raise ValueError(f"a {self.action.name} fault needs delay_s > 0")


@dataclass(slots=True)
class HubCounters:
    delivered: int = 0
    dropped: int = 0
    corrupted: int = 0
    delayed: int = 0


@dataclass(slots=True)
class _Rule:
    fault: Fault
    used: int = 0


class MemoryHub:
    """The segment. ``attach(node_id)`` gives a node its transport."""

    def __init__(self) -> None:
        self._nodes: dict[int, MemoryTransport] = {}
        self._rules: list[_Rule] = []
        self.counters = HubCounters()
        self._lock = threading.Lock()
        self._timer: threading.Thread | None = None
        self._wake = threading.Condition(self._lock)
        self._pending: list[tuple[int, int, MemoryTransport, bytes, int]] = []
        self._seq = itertools.count()
        self._closed = False

    def attach(self, node_id: int, *, groups: Iterable[Group] = ALL_GROUPS) -> MemoryTransport:
        """A new transport for `node_id` on this hub (one per node ID)."""
        return MemoryTransport(node_id, hub=self, groups=groups)

    def add_fault(self, fault: Fault) -> Fault:
        with self._lock:
            self._rules.append(_Rule(fault))
        return fault

    def remove_fault(self, fault: Fault) -> None:
        with self._lock:
            self._rules = [r for r in self._rules if r.fault is not fault]

    def fault_uses(self, fault: Fault) -> int:
        """How many frames `fault` has acted on."""
        return sum(r.used for r in self._rules if r.fault is fault)

    def inject(self, receiver: int, frame: bytes, src: int = 0) -> None:
        """Hand `receiver` arbitrary bytes as if from node `src` (no size checks): bad input."""
        self._nodes[receiver]._deliver(bytes(frame), now_ns(), src)

    # -- internals ---------------------------------------------------------------------------
    def _join(self, transport: MemoryTransport) -> None:
        with self._lock:
            if self._closed:
                raise ValueError("memory hub is closed")
            if transport.node_id in self._nodes:
                raise ValueError(f"node {transport.node_id} is already attached to this hub")
            self._nodes[transport.node_id] = transport

    def _leave(self, transport: MemoryTransport) -> None:
        with self._lock:
            if self._nodes.get(transport.node_id) is transport:
                del self._nodes[transport.node_id]

    def _route(self, sender: MemoryTransport, frame: bytes, dst: Destination) -> None:
        if isinstance(dst, Group):
            receivers = [
                t for n, t in self._nodes.items() if n != sender.node_id and dst in t.groups
            ]
        else:
            target = self._nodes.get(dst)
            receivers = [target] if target is not None else []
        for receiver in receivers:
            self._pass(sender.node_id, frame, dst, receiver)

    def _pass(self, src: int, frame: bytes, dst: Destination, receiver: MemoryTransport) -> None:
        rule = self._match(FaultContext(frame, src, dst, receiver.node_id)) if self._rules else None
        if rule is not None:
            fault = rule.fault
            if fault.action is FaultAction.DROP:
                self.counters.dropped += 1
                return
            if fault.action is FaultAction.CORRUPT:
                self.counters.corrupted += 1
                frame = bytes(fault.corrupt(frame))  # type: ignore[misc]
            else:
                self.counters.delayed += 1
                self._schedule(mono_ns() + int(fault.delay_s * 1e9), receiver, frame, src)
                if fault.action is FaultAction.DELAY:
                    return
        self.counters.delivered += 1
        receiver._deliver(frame, now_ns(), src)

    def _match(self, ctx: FaultContext) -> _Rule | None:
        with self._lock:
            for rule in self._rules:
                limit = rule.fault.limit
                if (limit is None or rule.used < limit) and rule.fault.match(ctx):
                    rule.used += 1
                    return rule
        return None

    def _schedule(self, due_ns: int, receiver: MemoryTransport, frame: bytes, src: int) -> None:
        with self._wake:
            heapq.heappush(self._pending, (due_ns, next(self._seq), receiver, frame, src))
            if self._timer is None:
                self._timer = threading.Thread(target=self._run_timer, name="memhub", daemon=True)
                self._timer.start()
            self._wake.notify()

    def _run_timer(self) -> None:
        with self._wake:
            while not self._closed:
                if not self._pending:
                    self._wake.wait()
                    continue
                wait_ns = self._pending[0][0] - mono_ns()
                if wait_ns > 0:
                    self._wake.wait(wait_ns / 1e9)
                    continue
                _, _, receiver, frame, src = heapq.heappop(self._pending)
                if not receiver.closed:
                    self.counters.delivered += 1
                    receiver._deliver(frame, now_ns(), src)

    def close(self) -> None:
        """Stop the delay thread and detach everyone."""
        with self._wake:
            self._closed = True
            self._pending.clear()
            self._wake.notify()
            nodes = list(self._nodes.values())
        for t in nodes:
            t.close()
        if self._timer is not None:
            self._timer.join(timeout=1)

    def __enter__(self) -> MemoryHub:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class MemoryTransport(Transport):
    """One node's port on a :class:`MemoryHub` (open it with ``hub.attach`` or
    ``open_transport("memory", hub=hub, node_id=n)``)."""

    name = "memory"

    def __init__(
        self, node_id: int, *, hub: MemoryHub, groups: Iterable[Group] = ALL_GROUPS
    ) -> None:
        super().__init__(node_id)
        self.hub = hub
        self.groups = frozenset(groups) | {Group.BROADCAST}
        self._queue: deque[tuple[bytes, int, int]] = deque()
        self._event = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_SEMAPHORE | os.EFD_CLOEXEC)
        try:
            hub._join(self)
        except BaseException:
            os.close(self._event)
            raise

    def fileno(self) -> int:
        return self._event

    def _deliver(self, frame: bytes, t_ns: int, src: int) -> None:
        if self._closed:
            return
        self._queue.append((frame, t_ns, src))
        try:
            os.eventfd_write(self._event, 1)
        except OSError:  # closed meanwhile by another thread: the frame is lost, as on a wire
            pass

    def _send(self, frame: bytes | bytearray | memoryview, dst: Destination) -> bool:
        self.hub._route(self, bytes(frame), dst)
        return True

    def _recv_nowait(self) -> Received | None:
        counters = self.counters
        while True:
            try:
                os.eventfd_read(self._event)
            except (BlockingIOError, OSError):
                return None
            frame, t_ns, src = self._queue.popleft()
            n = len(frame)
            if n < MIN_FRAME:
                counters.dropped_short += 1
                continue
            if n > MAX_FRAME:
                counters.dropped_oversize += 1
                continue
            counters.recv_frames += 1
            counters.recv_bytes += n
            node = src if 0 < src < 255 else None
            return Received(memoryview(frame), t_ns, src, node)

    def _close(self) -> None:
        self.hub._leave(self)
        self._queue.clear()
        os.close(self._event)
