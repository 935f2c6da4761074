"""SDO sequence layer: one reliable connection to one peer (DS 301 §6.3.2.3).

Each ASnd SDO frame carries two octets: ``ReceiveSequenceNumber<<2 | ReceiveCon`` (what this
side has received: the acknowledgement) and ``SendSequenceNumber<<2 | SendCon`` (this frame).
Sequence numbers count modulo 64; a frame with a command advances the sender's number by
one, a frame without one (acknowledgement, handshake) repeats the last number.

Connection set-up (client = initiator), then data::

    C→S  SendCon=INITIALIZATION  ReceiveCon=NO_CONNECTION    SSN=c  RSN=0
    S→C  SendCon=INITIALIZATION  ReceiveCon=INITIALIZATION   SSN=s  RSN=c
    C→S  SendCon=CONNECTION_VALID ReceiveCon=INITIALIZATION  SSN=c  RSN=s
    S→C  SendCon=CONNECTION_VALID ReceiveCon=CONNECTION_VALID SSN=s RSN=c    (connected)

Every accepted command frame is acknowledged: by the next frame this side sends (a response)
or, if none, by a frame without command. At most ``window`` command frames are in flight
unacknowledged; they are kept and sent again when the peer asks (ReceiveCon=ERROR_RESPONSE,
sent by a receiver that sees a gap in the numbers) or when no acknowledgement came within
``timeout_ns`` (then with SendCon=ACK_REQUEST). After ``retries`` such timeouts in a row the
connection is given up. A frame with SendCon=NO_CONNECTION closes the connection.

Timing: a POWERLINK node may send an ASnd only when the SoA invites it, so ``send`` only
enqueues and the DLL sends one frame per asynchronous phase. The timeout therefore spans many
cycles (default 50 ms = 50 cycles of 1 ms), and nothing here assumes a frame has left.
"""
from __future__ import annotations

import collections
import logging
from dataclasses import dataclass
from enum import Enum, auto
from typing import Callable

from epl.constants import SdoCon
from epl.frames import Sdo, SdoCommand

log = logging.getLogger("epl.sdo.sequence")

#: default acknowledgement timeout: generous, frames leave one per cycle at best
DEFAULT_TIMEOUT_NS = 50_000_000
DEFAULT_RETRIES = 3
#: command frames in flight unacknowledged (openPOWERLINK keeps a history of 5)
DEFAULT_WINDOW = 5
_MOD = 64
_HALF = 32

NO_CONNECTION = SdoCon.NO_CONNECTION
INITIALIZATION = SdoCon.INITIALIZATION
CONNECTION_VALID = SdoCon.CONNECTION_VALID
ERROR_RESPONSE = SdoCon.ERROR_RESPONSE
ACK_REQUEST = SdoCon.ACK_REQUEST


class SeqState(Enum):
    """Where one connection is in its life (client states on the left of the handshake)."""

    CLOSED = auto()
    INIT_REQUESTED = auto()  # client: step 1 sent
    INIT_ACKNOWLEDGED = auto()  # server: step 2 sent
    INIT_CONFIRMED = auto()  # client: step 3 sent
    CONNECTED = auto()


class SeqEvent(Enum):
    """What the sequence layer tells the command layer."""

    CONNECTED = auto()
    CLOSED_BY_PEER = auto()
    REINITIALISED = auto()  # the peer started a new connection over a running one
    TIMED_OUT = auto()  # no acknowledgement after all retries: connection given up


@dataclass(frozen=True)
class SeqConfig:
    timeout_ns: int = DEFAULT_TIMEOUT_NS
    retries: int = DEFAULT_RETRIES
    window: int = DEFAULT_WINDOW

    def __post_init__(self) -> None:
        if self.timeout_ns <= 0 or self.retries < 0 or not 1 <= self.window < _HALF:
            raise ValueError(f"bad SDO sequence layer configuration {self}")


@dataclass
class SeqCounters:
    frames_sent: int = 0
    frames_received: int = 0
    retransmissions: int = 0
    error_responses_sent: int = 0  # gaps seen: lost or reordered frames
    duplicates: int = 0
    timeouts: int = 0
    unexpected: int = 0  # frames that fit no state (answered with a close)


class SequenceLayer:
    """One SDO connection between ``local`` and ``remote``; ``initiator`` is the client side.

    ``send(frame)`` enqueues an ASnd; ``on_command(cmd)`` receives each command in order,
    exactly once; ``on_event(event)`` hears connection changes. Times are ns of one clock.
    """

    def __init__(self, local: int, remote: int, send: Callable[[Sdo], None],
                 on_command: Callable[[SdoCommand], None],
                 on_event: Callable[[SeqEvent], None], *, initiator: bool,
                 config: SeqConfig = SeqConfig(), initial_seq: int = 0) -> None:
        self.local, self.remote = local, remote
        self._send_frame = send
        self._on_command = on_command
        self._on_event = on_event
        self.initiator = initiator
        self.config = config
        self.state = SeqState.CLOSED
        self.counters = SeqCounters()
        self._initial_seq = initial_seq % _MOD
        self.tx_seq = self._initial_seq  # number of the last command frame sent
        self.rx_seq = 0  # number of the last command frame accepted from the peer
        self._history: collections.deque[tuple[int, SdoCommand]] = collections.deque()
        self._pending: collections.deque[SdoCommand] = collections.deque()
        self._deadline: int | None = None
        self._retry = 0
        self._gap_reported = False

    # -- upper layer -----------------------------------------------------------------------
    @property
    def idle(self) -> bool:
        """Nothing waiting to be sent or acknowledged."""
        return not self._history and not self._pending

    def send_command(self, cmd: SdoCommand, now: int) -> None:
        """Queue one command frame; opens the connection first if this side is the client."""
        self._pending.append(cmd)
        if self.state is SeqState.CLOSED and self.initiator:
            self.connect(now)
        else:
            self._flush(now)

    def connect(self, now: int) -> None:
        """Client: start the handshake (step 1)."""
        self._reset()
        self.state = SeqState.INIT_REQUESTED
        self._emit(INITIALIZATION, NO_CONNECTION, cmd=None, ssn=self.tx_seq, rsn=0)
        self._arm(now)

    def discard(self, keep: Callable[[SdoCommand], bool]) -> None:
        """Drop queued, not yet sent commands for which ``keep`` is false (an aborted transfer)."""
        self._pending = collections.deque(c for c in self._pending if keep(c))

    def close(self) -> None:
        """Close the connection (SendCon = ReceiveCon = NO_CONNECTION) and drop what is queued."""
        if self.state is not SeqState.CLOSED:
            self._emit(NO_CONNECTION, NO_CONNECTION)
        self.state = SeqState.CLOSED
        self._pending.clear()
        self._history.clear()
        self._deadline = None

    # -- frames from the peer --------------------------------------------------------------
    def receive(self, frame: Sdo, now: int) -> None:
        self.counters.frames_received += 1
        scon, rcon = frame.send_con, frame.receive_con
        st = self.state
        if scon == NO_CONNECTION:
            if st is SeqState.INIT_REQUESTED:
                return  # a close from an earlier connection; the handshake goes on
            if st is SeqState.INIT_CONFIRMED:
                self.connect(now)  # the server lost our step 1 (restarted): start again
                return
            if st is not SeqState.CLOSED:
                self._drop()
                self._on_event(SeqEvent.CLOSED_BY_PEER)
            return
        if scon == INITIALIZATION:
            if rcon == NO_CONNECTION and not self.initiator:  # step 1, at the server
                self._reset()
                self._pending.clear()
                self.rx_seq = frame.send_sequence_number
                self.state = SeqState.INIT_ACKNOWLEDGED
                self._emit(INITIALIZATION, INITIALIZATION)
                self._arm(now)
                if st is SeqState.CONNECTED:
                    self._on_event(SeqEvent.REINITIALISED)
            elif rcon == INITIALIZATION and self.initiator and st in (
                    SeqState.INIT_REQUESTED, SeqState.INIT_CONFIRMED):  # step 2, at the client
                self.rx_seq = frame.send_sequence_number
                self.state = SeqState.INIT_CONFIRMED
                self._emit(CONNECTION_VALID, INITIALIZATION)
                self._arm(now)
            else:
                self._unexpected(frame)
            return
        # SendCon CONNECTION_VALID or ACK_REQUEST
        if st is SeqState.INIT_ACKNOWLEDGED and rcon == INITIALIZATION:  # step 3, at the server
            self.state = SeqState.CONNECTED
            self._disarm()
            self._emit(CONNECTION_VALID, CONNECTION_VALID)
            self._on_event(SeqEvent.CONNECTED)
            self._flush(now)
            return
        if st is SeqState.INIT_CONFIRMED and rcon in (CONNECTION_VALID, ERROR_RESPONSE):
            self.state = SeqState.CONNECTED  # step 4, at the client
            self._disarm()
            self._on_event(SeqEvent.CONNECTED)
            self._flush(now)
            if frame.command is None:
                return
            st = SeqState.CONNECTED  # a first command with the confirmation: take it below
        if st is not SeqState.CONNECTED:
            self._unexpected(frame)
            return
        if rcon == INITIALIZATION:
            # the peer repeats step 3: our step 4 was lost
            if not self.initiator:
                self._emit(CONNECTION_VALID, CONNECTION_VALID)
            return
        self._acknowledged(frame.receive_sequence_number, now)
        if rcon == ERROR_RESPONSE:
            self._retransmit(now, ack_request=False)
        sent_before = self.counters.frames_sent
        diff = (frame.send_sequence_number - self.rx_seq) % _MOD
        ack = False
        if diff == 1:
            self.rx_seq = frame.send_sequence_number
            self._gap_reported = False
            ack = True
            if frame.command is not None:
                self._on_command(frame.command)
        elif diff == 0 or diff >= _HALF:
            # a frame without command, or one we already have (duplicate / retransmission)
            if frame.command is not None:
                self.counters.duplicates += 1
            ack = scon == ACK_REQUEST
        else:
            # a gap: frames between were lost (or come later): ask once for all after rx_seq
            # (again only if the sender asks), not for every frame of the window
            if not self._gap_reported or scon == ACK_REQUEST:
                self._gap_reported = True
                self.counters.error_responses_sent += 1
                self._emit(CONNECTION_VALID, ERROR_RESPONSE)
            return
        if self.state is SeqState.CONNECTED:
            self._flush(now)
            if ack and self.counters.frames_sent == sent_before:
                self._emit(CONNECTION_VALID, CONNECTION_VALID)

    # -- time ------------------------------------------------------------------------------
    def tick(self, now: int) -> None:
        """Retransmit or give up when an acknowledgement is overdue."""
        if self._deadline is None or now < self._deadline:
            return
        self.counters.timeouts += 1
        if self._retry >= self.config.retries:
            log.info("SDO %d->%d: no answer after %d retries, connection given up",
                     self.local, self.remote, self._retry)
            self.close()
            self._on_event(SeqEvent.TIMED_OUT)
            return
        self._retry += 1
        st = self.state
        if st is SeqState.INIT_REQUESTED:
            self._emit(INITIALIZATION, NO_CONNECTION, ssn=self.tx_seq, rsn=0)
        elif st is SeqState.INIT_ACKNOWLEDGED:
            self._emit(INITIALIZATION, INITIALIZATION)
        elif st is SeqState.INIT_CONFIRMED:
            self._emit(CONNECTION_VALID, INITIALIZATION)
        elif st is SeqState.CONNECTED:
            self._retransmit(now, ack_request=True)
        self._deadline = now + self.config.timeout_ns

    # -- internals -------------------------------------------------------------------------
    def _emit(self, scon: int, rcon: int, cmd: SdoCommand | None = None,
              ssn: int | None = None, rsn: int | None = None) -> None:
        self.counters.frames_sent += 1
        self._send_frame(Sdo(self.remote, self.local,
                             self.rx_seq if rsn is None else rsn, int(rcon),
                             self.tx_seq if ssn is None else ssn, int(scon), cmd))

    def _flush(self, now: int) -> None:
        window = self.config.window
        while self._pending and self.state is SeqState.CONNECTED and len(self._history) < window:
            cmd = self._pending.popleft()
            self.tx_seq = (self.tx_seq + 1) % _MOD
            self._history.append((self.tx_seq, cmd))
            full = len(self._history) >= window
            self._emit(ACK_REQUEST if full else CONNECTION_VALID, CONNECTION_VALID, cmd)
            if self._deadline is None:
                self._arm(now)

    def _acknowledged(self, rsn: int, now: int) -> None:
        h = self._history
        done = False
        while h and (rsn - h[0][0]) % _MOD < _HALF:
            h.popleft()
            done = True
        if done:
            self._retry = 0
            if h:
                self._arm(now)
            else:
                self._disarm()

    def _retransmit(self, now: int, *, ack_request: bool) -> None:
        last = len(self._history) - 1
        for i, (seq, cmd) in enumerate(self._history):
            self.counters.retransmissions += 1
            scon = ACK_REQUEST if ack_request and i == last else CONNECTION_VALID
            self._emit(scon, CONNECTION_VALID, cmd, ssn=seq)
        if self._history:
            self._arm(now)

    def _unexpected(self, frame: Sdo) -> None:
        # no connection this frame fits: tell the peer to start again (as openPOWERLINK does)
        self.counters.unexpected += 1
        log.debug("SDO %d->%d: unexpected frame in %s: %s", self.local, self.remote,
                  self.state.name, frame)
        if self.state is SeqState.CLOSED:
            self._emit(NO_CONNECTION, NO_CONNECTION, ssn=frame.receive_sequence_number,
                       rsn=frame.send_sequence_number)

    def _arm(self, now: int) -> None:
        self._deadline = now + self.config.timeout_ns

    def left(self, now: int) -> None:
        """A frame of this connection has just left the node (a transport that queues frames
        for a slot, as the MN's asynchronous phase does, says so): the acknowledgement timer
        runs from now, not from when the frame was queued. With many CNs configured at once,
        a frame waits behind the others' for one SoA each; timed from the queue it expired
        before it was ever sent."""
        if self._deadline is not None:
            self._deadline = now + self.config.timeout_ns

    def _disarm(self) -> None:
        self._deadline = None
        self._retry = 0

    def _drop(self) -> None:
        self.state = SeqState.CLOSED
        self._pending.clear()
        self._history.clear()
        self._deadline = None

    def _reset(self) -> None:
        self._history.clear()
        self._deadline = None
        self._retry = 0
        self.rx_seq = 0
        self._gap_reported = False
