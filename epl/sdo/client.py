"""SDO client: reads and writes other nodes' objects, as futures (DS 301 §6.3).

One sequence-layer connection per server node, opened on first use and kept; transfers to one
node run one after another, transfers to different nodes in parallel. A future fails with
:class:`~epl.sdo.errors.SdoAbortError` (the server's abort code, or the client's own when the
answer is malformed), :class:`~epl.sdo.errors.SdoTimeoutError` (no answer: the sequence layer
gave up, or the transfer exceeded ``transfer_timeout_ns``) or
:class:`~epl.sdo.errors.SdoConnectionClosed` (the server closed the connection).

Thread-safe: ``read``/``write`` may be called from any thread (an asyncio loop through
:func:`sdo_read` / :func:`sdo_write`) while the DLL thread calls ``handle`` and ``tick``.
``send`` only enqueues: the MN sends one ASnd per asynchronous phase.
"""
from __future__ import annotations

import asyncio
import collections
import logging
import threading
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Callable

from epl.clock import mono_ns
from epl.constants import SdoAbortCode as A
from epl.constants import SdoCommandId as C
from epl.constants import SdoSegmentation as G
from epl.frames import Sdo, SdoCommand
from epl.sdo import command as cl
from epl.sdo.errors import SdoAbortError, SdoConnectionClosed, SdoTimeoutError
from epl.sdo.sequence import SeqConfig, SeqEvent, SequenceLayer, SeqState
from epl.sdo.timebase import TimeBase

log = logging.getLogger("epl.sdo.client")


@dataclass
class ClientCounters:
    transfers: int = 0
    completed: int = 0
    aborted: int = 0  # by the server's abort
    timed_out: int = 0
    frames_ignored: int = 0


class _Transfer:
    def __init__(self, kind: int, index: int, sub: int, data: bytes, future: Future) -> None:
        self.kind, self.index, self.sub, self.data, self.future = kind, index, sub, data, future
        self.tid = -1
        self.deadline = 0
        self.rx: cl.Reassembler | None = None


class _Connection:
    """The client side of one server's connection and its queue of transfers."""

    def __init__(self, client: "SdoClient", node: int) -> None:
        self.client = client
        self.node = node
        self.seq = SequenceLayer(client.local_node, node, client._send, self._on_command,
                                 self._on_event, initiator=True, config=client.seq_config,
                                 initial_seq=client.initial_seq)
        self.queue: collections.deque[_Transfer] = collections.deque()
        self.active: _Transfer | None = None
        self._tid = 0

    def submit(self, t: _Transfer, now: int) -> None:
        self.queue.append(t)
        if self.active is None:
            self._start_next(now)

    def _start_next(self, now: int) -> None:
        while self.active is None and self.queue:
            t = self.queue.popleft()
            if not t.future.set_running_or_notify_cancel():
                continue  # cancelled while queued
            self._tid = (self._tid + 1) & 0xFF
            t.tid = self._tid
            t.deadline = now + self.client.transfer_timeout_ns
            self.active = t
            cli = self.client
            if t.kind == C.WRITE_BY_INDEX:
                cmds = cl.write_request(t.tid, t.index, t.sub, t.data, cli.max_segment)
            else:
                cmds = [cl.read_request(t.tid, t.index, t.sub)]
            for c in cmds:
                self.seq.send_command(c, now)

    def _finish(self, result: object = None, error: BaseException | None = None) -> None:
        t, self.active = self.active, None
        if t is None:
            return
        if error is None:
            self.client.counters.completed += 1
            t.future.set_result(result)
        else:
            t.future.set_exception(error)
        self._start_next(self.client._last_now)

    def _fail_all(self, error_type: type[BaseException], message: str) -> None:
        pending = ([self.active] if self.active else []) + list(self.queue)
        self.active = None
        self.queue.clear()
        for t in pending:
            if not t.future.running() and not t.future.set_running_or_notify_cancel():
                continue  # cancelled while queued
            t.future.set_exception(error_type(f"SDO node {self.node} 0x{t.index:04X}/"
                                              f"{t.sub}: {message}"))

    def _on_event(self, event: SeqEvent) -> None:
        if event is SeqEvent.TIMED_OUT:
            n = (1 if self.active else 0) + len(self.queue)
            self.client.counters.timed_out += n
            self._fail_all(SdoTimeoutError, "no answer, connection given up")
        elif event is SeqEvent.CLOSED_BY_PEER:
            self._fail_all(SdoConnectionClosed, "the server closed the connection")

    def _client_abort(self, code: int, why: str) -> None:
        t = self.active
        if t is None:
            return
        self.seq.discard(lambda c: c.transaction_id != t.tid)
        self.seq.send_command(cl.abort(t.tid, t.kind, code, response=False),
                              self.client._last_now)
        self._finish(error=SdoAbortError(code, why))

    def _on_command(self, cmd: SdoCommand) -> None:
        t = self.active
        if t is None or cmd.transaction_id != t.tid or not cmd.response:
            self.client.counters.frames_ignored += 1
            return  # a late answer of a transfer that was given up
        if cmd.abort:
            self.client.counters.aborted += 1
            code = cl.abort_code(cmd)
            self.seq.discard(lambda c: c.transaction_id != t.tid)  # unsent segments
            self._finish(error=SdoAbortError(code, f"node {self.node} 0x{t.index:04X}/{t.sub}"))
            return
        if cmd.command_id != t.kind:
            self._client_abort(A.GENERAL_ERROR, f"answer to command 0x{cmd.command_id:02X}")
            return
        if t.kind == C.WRITE_BY_INDEX:
            self._finish(None)
            return
        seg = cmd.segmentation
        try:
            if seg == G.EXPEDITED:
                self._finish(cmd.payload)
            elif seg == G.INITIATE:
                t.rx = cl.Reassembler(cmd, self.client.max_read_size)
            elif t.rx is None:
                raise SdoAbortError(A.COMMAND_INVALID, "segment before INITIATE")
            else:
                data = t.rx.add(cmd)
                if data is not None:
                    self._finish(data)
        except SdoAbortError as exc:
            self._client_abort(exc.code, str(exc))

    def tick(self, now: int) -> None:
        self.seq.tick(now)
        t = self.active
        if t is not None and now >= t.deadline:
            self.client.counters.timed_out += 1
            self.seq.discard(lambda c: c.transaction_id != t.tid)
            self.seq.send_command(cl.abort(t.tid, t.kind, A.PROTOCOL_TIMED_OUT, response=False),
                                  now)
            self._finish(error=SdoTimeoutError(f"SDO node {self.node} 0x{t.index:04X}/{t.sub}: "
                                               "transfer timed out"))


class SdoClient:
    """The SDO client of one node (the MN, or a test).

    ``timeout_ns``/``retries``/``window``: the sequence layer (see
    :mod:`epl.sdo.sequence`); ``transfer_timeout_ns``: the most one transfer may take, queue
    time at the server's DLL included (default 2 s: a 1 kB transfer needs ~12 ASnd slots);
    ``max_segment``: the largest SegmentSize sent (see :mod:`epl.sdo.command`).
    """

    def __init__(self, local_node: int, send: Callable[[Sdo], None], *,
                 timeout_ns: int = SeqConfig.timeout_ns, retries: int = SeqConfig.retries,
                 window: int = SeqConfig.window, max_segment: int = cl.DEFAULT_MAX_SEGMENT,
                 transfer_timeout_ns: int = 2_000_000_000, max_read_size: int = 1 << 20,
                 initial_seq: int = 0, clock: Callable[[], int] = mono_ns) -> None:
        self.local_node = local_node
        self._send = send
        self.seq_config = SeqConfig(timeout_ns, retries, window)
        self.max_segment = max_segment
        self.transfer_timeout_ns = transfer_timeout_ns
        self.max_read_size = max_read_size
        self.initial_seq = initial_seq
        self._time = TimeBase(clock, "SDO client")
        self._last_now = 0
        self._lock = threading.RLock()
        self._connections: dict[int, _Connection] = {}
        self.counters = ClientCounters()

    def _connection(self, node: int) -> _Connection:
        c = self._connections.get(node)
        if c is None:
            c = self._connections[node] = _Connection(self, node)
        return c

    def _submit(self, node: int, kind: int, index: int, sub: int, data: bytes) -> Future:
        if not 1 <= node <= 254 or node == self.local_node:
            raise ValueError(f"SDO to node {node}: not a POWERLINK node ID of a peer")
        if not 0 <= index <= 0xFFFF or not 0 <= sub <= 0xFF:
            raise ValueError(f"0x{index:X}/{sub}: index or sub-index out of range")
        fut: Future = Future()
        with self._lock:
            self._last_now = now = self._time.now()
            self.counters.transfers += 1
            self._connection(node).submit(_Transfer(kind, index, sub, bytes(data), fut), now)
        return fut

    def read(self, node: int, index: int, sub: int = 0) -> "Future[bytes]":
        """ReadByIndex: the future's result is the object's wire encoding."""
        return self._submit(node, C.READ_BY_INDEX, index, sub, b"")

    def write(self, node: int, index: int, sub: int, data: bytes) -> "Future[None]":
        """WriteByIndex of ``data`` (the object's wire encoding)."""
        return self._submit(node, C.WRITE_BY_INDEX, index, sub, data)

    def handle(self, frame: Sdo) -> None:
        """Take one SDO frame addressed to this node."""
        if frame.dst != self.local_node:
            self.counters.frames_ignored += 1
            return
        with self._lock:
            self._last_now = now = self._time.now()
            c = self._connections.get(frame.src)
            if c is None:
                c = self._connection(frame.src)  # answers a stray frame with a close
            c.seq.receive(frame, now)

    def left(self, frame: Sdo) -> None:
        """``frame`` (one of ours) has just been sent: its connection's timer runs from now."""
        with self._lock:
            c = self._connections.get(frame.dst)
            if c is not None:
                c.seq.left(self._time.now())

    def tick(self, now_ns: int | None = None) -> None:
        """Drive retransmissions and timeouts; call every cycle (or every few ms)."""
        with self._lock:
            self._last_now = now = self._time.now(now_ns)
            for c in list(self._connections.values()):
                c.tick(now)

    def close(self, node: int | None = None) -> None:
        """Close the connection to ``node`` (all if None); running transfers fail."""
        with self._lock:
            for n in [node] if node is not None else list(self._connections):
                c = self._connections.pop(n, None)
                if c is not None:
                    c.seq.close()
                    c._fail_all(SdoConnectionClosed, "closed by the client")

    def connection_state(self, node: int) -> SeqState:
        c = self._connections.get(node)
        return c.seq.state if c else SeqState.CLOSED

    def busy(self, node: int | None = None) -> bool:
        """A transfer is running or queued (to ``node``, or to any)."""
        with self._lock:
            cs = [self._connections.get(node)] if node is not None else self._connections.values()
            return any(c is not None and (c.active or c.queue or not c.seq.idle) for c in cs)


async def sdo_read(client: SdoClient, node: int, index: int, sub: int = 0) -> bytes:
    """``await`` an SDO read (the DLL thread keeps calling ``handle``/``tick``)."""
    return await asyncio.wrap_future(client.read(node, index, sub))


async def sdo_write(client: SdoClient, node: int, index: int, sub: int, data: bytes) -> None:
    await asyncio.wrap_future(client.write(node, index, sub, data))
