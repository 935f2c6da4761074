"""The plant's inputs from zenoh, polled between ticks instead of handed over in callbacks.

The drive's angles arrive at up to 1 kHz, the I/O node's outputs on change and every 100 ms,
a user's button presses now and then. A Python callback per sample would run on a thread of
zenoh-python's, wake it and take the GIL a thousand times a second for data the tick only reads
once. So each key is a zenoh channel: angles and outputs a ring of one (the tick applies the
newest only, as it always did), buttons a FIFO (every press counts); the tick drains them with
``try_recv`` (well under a microsecond when empty) and decodes what it takes with a precompiled
struct (bus.record_struct) rather than the generic decoder. A payload that is not the one-record
layout goes through bus.decode; one that does not decode is counted and dropped.

Counting: a ring keeps the newest sample only, so how many arrived is read from the publisher's
sequence numbers (received = taken + the ones overtaken in the ring, per publisher epoch).
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from appliances.common import bus
from appliances.common.bus import Button, Key

#: FIFO depth for button commands: a burst of presses between two ticks fits many times
BUTTON_FIFO = 256


@dataclass
class InputStats:
    outputs_received: int = 0
    angles_received: int = 0
    angles_taken: int = 0  # the newest sample of a tick, applied (the rest were overtaken)
    button_cmds: int = 0
    bad_button_cmds: int = 0
    malformed: int = 0  # payloads of any input key that did not decode (dropped)


class _SeqCount:
    """Messages of a stream from its sequence numbers: +1 per sample taken, + the gap before it
    (overtaken in the ring or lost); a new epoch (the publisher restarted) starts over."""

    __slots__ = ("epoch", "seq")

    def __init__(self) -> None:
        self.epoch: int | None = None
        self.seq = -1

    def count(self, epoch: int, seq: int) -> int:
        if epoch != self.epoch:
            self.epoch, self.seq = epoch, seq
            return 1
        n = seq - self.seq
        if n <= 0:  # reordered or repeated: counted once, the newer state stays
            return 1
        self.seq = seq
        return n


class _RecordDecoder:
    """One-record messages of a key unpacked in one struct call; others through bus.decode."""

    def __init__(self, key: str, record_format: str) -> None:
        self.schema = bus.SCHEMAS[key]
        self.st = bus.record_struct(key, record_format)
        self.array = self.schema.arrays[0].name

    def __call__(self, payload: bytes) -> tuple[int, int, tuple] | None:
        """(epoch, seq, fields of the last record), or None for an empty message; raises
        bus.PayloadError for what does not decode."""
        if len(payload) == self.st.size:
            f = self.st.unpack(payload)
            if (f[0] == bus.PAYLOAD_MAGIC and f[1] == bus.PAYLOAD_VERSION
                    and f[2] == self.schema.schema_id and f[8] == 1 and f[9] == 1):
                return f[4], f[5], f[10:]
        msg = bus.decode(self.schema, payload)
        rec = msg[self.array]
        if not len(rec):
            return None
        return msg.epoch, msg.seq, tuple(rec[-1].tolist())


class PolledInputs:
    """The three input keys as zenoh channels; :meth:`poll` once per tick returns what changed."""

    def __init__(self, session: object) -> None:
        import zenoh

        self.stats = InputStats()
        self._outputs = session.declare_subscriber(Key.OUTPUTS, zenoh.handlers.RingChannel(1))
        self._angles = session.declare_subscriber(Key.ANGLES, zenoh.handlers.RingChannel(1))
        self._buttons = session.declare_subscriber(Key.BUTTON_CMD,
                                                   zenoh.handlers.FifoChannel(BUTTON_FIFO))
        self._dec_outputs = _RecordDecoder(Key.OUTPUTS, "<qBB")
        self._dec_angles = _RecordDecoder(Key.ANGLES, "<qdd")
        self._n_outputs = _SeqCount()
        self._n_angles = _SeqCount()
        self._button_schema = bus.SCHEMAS[Key.BUTTON_CMD]

    def _decode(self, sample: object, dec: _RecordDecoder) -> tuple[int, int, tuple] | None:
        try:
            return dec(sample.payload.to_bytes())
        except (bus.PayloadError, struct.error, ValueError):
            self.stats.malformed += 1
            return None

    def _on_outputs(self, sample: object) -> tuple[int, bool] | None:
        got = self._decode(sample, self._dec_outputs)
        if got is None:
            return None
        epoch, seq, (_t, valves, light) = got
        self.stats.outputs_received += self._n_outputs.count(epoch, seq)
        return int(valves), bool(light)

    def _on_angles(self, sample: object) -> tuple[float, float] | None:
        got = self._decode(sample, self._dec_angles)
        if got is None:
            return None
        epoch, seq, (_t, m1, m2) = got
        self.stats.angles_received += self._n_angles.count(epoch, seq)
        if not (math.isfinite(m1) and math.isfinite(m2)):
            return None
        self.stats.angles_taken += 1
        return float(m1), float(m2)

    def _on_buttons(self, sample: object, out: list[tuple[int, bool]]) -> None:
        try:
            msg = bus.decode(self._button_schema, sample.payload.to_bytes())
        except bus.PayloadError:
            self.stats.malformed += 1
            return
        for b, p in zip(np.asarray(msg["cmd"]["button"]).tolist(),
                        np.asarray(msg["cmd"]["pressed"]).tolist()):
            if b in Button._value2member_map_ and p in (0, 1):
                out.append((b, bool(p)))
                self.stats.button_cmds += 1
            else:
                self.stats.bad_button_cmds += 1

    def outputs(self) -> tuple[int, bool] | None:
        """The newest (valves, light) since the last call, or None."""
        sample = self._outputs.try_recv()
        return None if sample is None else self._on_outputs(sample)

    def angles(self) -> tuple[float, float] | None:
        """The newest finite (motor1_rad, motor2_rad) since the last call, or None."""
        sample = self._angles.try_recv()
        return None if sample is None else self._on_angles(sample)

    def buttons(self) -> list[tuple[int, bool]]:
        """Every valid (button, pressed) command since the last call, in order."""
        out: list[tuple[int, bool]] = []
        while (sample := self._buttons.try_recv()) is not None:
            self._on_buttons(sample, out)
        return out

    def apply(self, plant: object) -> bool:
        """Once per tick: the newest outputs and angles and every button command handed to the
        plant (the same as the three calls above, in fewer steps); True if a button came."""
        sample = self._outputs.try_recv()
        if sample is not None and (out := self._on_outputs(sample)) is not None:
            plant.set_outputs(*out)
        sample = self._angles.try_recv()
        if sample is not None and (ang := self._on_angles(sample)) is not None:
            plant.set_angles(*ang)
        sample = self._buttons.try_recv()
        if sample is None:
            return False
        cmds: list[tuple[int, bool]] = []
        while sample is not None:
            self._on_buttons(sample, cmds)
            sample = self._buttons.try_recv()
        for b, pressed in cmds:
            plant.set_button(Button(b), pressed)
        return True

    def close(self) -> None:
        for s in (self._outputs, self._angles, self._buttons):
            s.undeclare()
