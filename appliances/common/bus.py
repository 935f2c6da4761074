"""The cell's zenoh bus: session set-up, key expressions and the versioned binary payloads.

Every appliance talks to the plant (and to each other outside POWERLINK) through this module, so
one place fixes how sessions find each other, what each key carries and how a receiver notices a
lost or reordered message.

Sessions: peer mode with explicit endpoints and multicast scouting OFF, because multicast does not
cross the cell's network namespaces or container networks. On one host the plant listens on
``tcp/127.0.0.1:7447`` (PLANT_ENDPOINT) and every other process connects to it; gossip (on, zenoh's
default) then lets peers that also listen find each other through the plant. Every session of
the cell runs zenoh's runtimes on one thread (ZENOH_RUNTIME below).

Payload (all little-endian), one zenoh sample = one message::

    offset size field
    0      4    magic     b"EPLC"
    4      1    version   PAYLOAD_VERSION (1)
    5      1    schema    Schema.schema_id (which key layout follows)
    6      2    flags     reserved, 0
    8      4    epoch     random per publisher instance: a restart is not mistaken for a reorder
    12     8    seq       u64, +1 per message of this publisher, from 0
    20     8    t_data_ns i64 CLOCK_REALTIME ns of the data (sensor time: end of an event batch,
                          exposure start of a frame, sample time of angles / outputs)
    28     8    t_sent_ns i64 CLOCK_REALTIME ns when the message was encoded (latency = recv - this)
    36     4    count     u32, length of the first array (events, frames, samples)
    40     4*k  shape     the dimensions of each array in schema order (k = sum of their ndims)
    ...         data      each array's raw bytes in schema order, C order, no padding

The dtype and ndim of each array are fixed by the schema (documented in SCHEMAS below), only the
shapes travel; the decoder checks that the byte count adds up, so truncated or foreign payloads are
counted and dropped, never raised into a callback.
"""
from __future__ import annotations

import json
import math
import os
import queue
import struct
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from appliances.common.events import EVENT_DTYPE, LABEL_DTYPE
from epl.clock import now_ns

#: the plant's default listen endpoint on one host; everyone else connects here
PLANT_ENDPOINT = "tcp/127.0.0.1:7447"
PAYLOAD_MAGIC = b"EPLC"
PAYLOAD_VERSION = 1
_HEADER = struct.Struct("<4sBBHIQqqI")
HEADER_SIZE = _HEADER.size  # 40


class Key:
    """Key expressions of the cell (one constant per stream; the schema of each is in SCHEMAS)."""

    EVENTS = "cell/plant/events"  # event camera stream, batches of EVENT_DTYPE
    LABELS = "cell/plant/labels"  # ground-truth label per event, same seq as the EVENTS batch
    FRAMES = "cell/plant/frames"  # frame camera, one 480x640 u8 image per message
    TRUTH = "cell/plant/truth"  # ground truth: ball, light, valves, robot TCP, buttons
    BUTTONS = "cell/plant/buttons"  # state of the E-stops and reset (on change and at 10 Hz)
    BUTTON_CMD = "cell/user/buttons"  # a user pressing / releasing a button (eplcell button)
    ANGLES = "cell/drive/angles"  # motor angles published by cn_drive
    OUTPUTS = "cell/io/outputs"  # valve and light outputs published by cn_io
    STO_WIRE = "cell/safety/relay"  # cn_io's safety relay -> cn_drive's STO input (a wire)
    SENSOR_OUTPUT = "cell/plant/sensor_output"  # what the plant's sensors put out so far (10 Hz)


# --- record layouts ------------------------------------------------------------------------------

#: one frame camera exposure
FRAME_META_DTYPE = np.dtype([
    ("t_start_ns", "<i8"),  # exposure start, CLOCK_REALTIME
    ("t_end_ns", "<i8"),  # exposure end
    ("index", "<u4"),  # frame counter from 0
    ("light", "u1"),  # table light output during the exposure (0/1)
])

#: ground truth, one record per physics publish tick
TRUTH_DTYPE = np.dtype([
    ("t_ns", "<i8"),
    ("ball_x_mm", "<f4"), ("ball_y_mm", "<f4"),  # ball centre, table frame
    ("ball_vx_mm_s", "<f4"), ("ball_vy_mm_s", "<f4"),
    ("ball_u_px", "<f4"), ("ball_v_px", "<f4"),  # ball centre on the event camera (calibrated)
    ("tcp_x_mm", "<f4"), ("tcp_y_mm", "<f4"),  # robot TCP from forward kinematics (NaN if unknown)
    ("motor1_rad", "<f4"), ("motor2_rad", "<f4"),  # last angles received from the drive
    ("light", "<f4"),  # table light level 0..1 (it ramps)
    ("valves", "u1"),  # bit i = valve i open
    ("buttons", "u1"),  # bit 0 estop-cabinet, 1 estop-robot, 2 reset (1 = pressed)
])

#: motor angles from the drive: radians, counter-clockwise from table +x at each motor (fivebar.py)
ANGLES_DTYPE = np.dtype([("t_ns", "<i8"), ("motor1_rad", "<f8"), ("motor2_rad", "<f8")])

#: digital outputs of the I/O node that the plant obeys
OUTPUTS_DTYPE = np.dtype([("t_ns", "<i8"), ("valves", "u1"), ("light", "u1")])

#: the hard-wired STO signal from the I/O node's safety relay to the drive, one sample: closed = 1
#: means STO supply live (torque allowed); state is RelayState_U8 (cn_io/process_data.py), inputs
#: the relay's input byte. Sent on change and every few ms: a silent wire reads as STO active.
STO_WIRE_DTYPE = np.dtype([("t_ns", "<i8"), ("closed", "u1"), ("state", "u1"), ("inputs", "u1")])


class Button(IntEnum):
    """The three inputs a user can press; the value is the bit in TRUTH/BUTTONS masks."""

    ESTOP_CABINET = 0
    ESTOP_ROBOT = 1
    RESET = 2


#: plant -> cn_io: pressed = 1 (an E-stop latches until released; reset is momentary)
BUTTONS_DTYPE = np.dtype([("t_ns", "<i8"), ("estop_cabinet", "u1"), ("estop_robot", "u1"),
                          ("reset", "u1")])
#: user -> plant: one press or release
BUTTON_CMD_DTYPE = np.dtype([("t_ns", "<i8"), ("button", "u1"), ("pressed", "u1")])

#: the plant's sensors' output since it started, cumulative: a reader takes rates from two records
#: (the scorer reports data rates from it instead of receiving every frame and event batch)
SENSOR_OUTPUT_DTYPE = np.dtype([
    ("t_ns", "<i8"),
    ("event_messages", "<u8"), ("events", "<u8"), ("event_bytes", "<u8"),
    ("frame_messages", "<u8"), ("frame_bytes", "<u8"),
])


@dataclass(frozen=True, slots=True)
class ArraySpec:
    name: str
    dtype: np.dtype
    ndim: int = 1


@dataclass(frozen=True, slots=True)
class Schema:
    """What one key carries: an id (byte 5 of the header) and its arrays in order."""

    key: str
    schema_id: int
    arrays: tuple[ArraySpec, ...]


SCHEMAS: dict[str, Schema] = {s.key: s for s in (
    Schema(Key.EVENTS, 1, (ArraySpec("events", EVENT_DTYPE),)),
    Schema(Key.LABELS, 2, (ArraySpec("labels", LABEL_DTYPE),)),
    Schema(Key.FRAMES, 3, (ArraySpec("meta", FRAME_META_DTYPE), ArraySpec("image", np.dtype("u1"), 2))),
    Schema(Key.TRUTH, 4, (ArraySpec("truth", TRUTH_DTYPE),)),
    Schema(Key.ANGLES, 5, (ArraySpec("angles", ANGLES_DTYPE),)),
    Schema(Key.OUTPUTS, 6, (ArraySpec("outputs", OUTPUTS_DTYPE),)),
    Schema(Key.BUTTONS, 7, (ArraySpec("buttons", BUTTONS_DTYPE),)),
    Schema(Key.BUTTON_CMD, 8, (ArraySpec("cmd", BUTTON_CMD_DTYPE),)),
    Schema(Key.STO_WIRE, 9, (ArraySpec("relay", STO_WIRE_DTYPE),)),
    Schema(Key.SENSOR_OUTPUT, 10, (ArraySpec("output", SENSOR_OUTPUT_DTYPE),)),
)}


class PayloadError(ValueError):
    """A payload that does not decode (wrong magic, version, schema or size)."""


@dataclass(frozen=True, slots=True)
class Message:
    epoch: int
    seq: int
    t_data_ns: int
    t_sent_ns: int
    arrays: dict[str, np.ndarray]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]


def _header(schema: Schema, epoch: int, seq: int, t_data_ns: int | None, t_sent_ns: int | None,
            count: int) -> tuple:
    """The header's fields in order (t_sent_ns None: now; t_data_ns None: t_sent_ns)."""
    sent = now_ns() if t_sent_ns is None else t_sent_ns
    return (PAYLOAD_MAGIC, PAYLOAD_VERSION, schema.schema_id, 0, epoch & 0xFFFFFFFF, seq,
            sent if t_data_ns is None else t_data_ns, sent, count)


def encode(schema: Schema, arrays: Mapping[str, np.ndarray] | Sequence[np.ndarray], *, seq: int,
           epoch: int = 0, t_data_ns: int | None = None, t_sent_ns: int | None = None) -> bytes:
    """Pack arrays (by name or in schema order) behind a header; dtypes are cast to the schema's."""
    seqs = [arrays[a.name] for a in schema.arrays] if isinstance(arrays, Mapping) else list(arrays)
    if len(seqs) != len(schema.arrays):
        raise ValueError(f"{schema.key}: expected {len(schema.arrays)} arrays, got {len(seqs)}")
    parts: list[np.ndarray] = []
    dims: list[int] = []
    for spec, arr in zip(schema.arrays, seqs):
        a = np.ascontiguousarray(arr, dtype=spec.dtype)
        if a.ndim != spec.ndim:
            raise ValueError(f"{schema.key}.{spec.name}: ndim {a.ndim}, schema says {spec.ndim}")
        dims.extend(a.shape)
        parts.append(a)
    head = _HEADER.pack(*_header(schema, epoch, seq, t_data_ns, t_sent_ns,
                                 parts[0].shape[0] if parts[0].ndim else 1))
    return b"".join([head, struct.pack(f"<{len(dims)}I", *dims), *(memoryview(p).cast("B") for p in parts)])


def decode(schema: Schema, payload: bytes | memoryview) -> Message:
    """Inverse of encode(); raises PayloadError on anything that does not add up."""
    buf = memoryview(payload)
    if len(buf) < HEADER_SIZE:
        raise PayloadError(f"{schema.key}: {len(buf)} bytes, shorter than the header")
    magic, version, sid, _flags, epoch, seq, t_data, t_sent, count = _HEADER.unpack_from(buf)
    if magic != PAYLOAD_MAGIC:
        raise PayloadError(f"{schema.key}: bad magic {bytes(magic)!r}")
    if version != PAYLOAD_VERSION:
        raise PayloadError(f"{schema.key}: payload version {version}, this code reads {PAYLOAD_VERSION}")
    if sid != schema.schema_id:
        raise PayloadError(f"{schema.key}: schema id {sid}, expected {schema.schema_id}")
    ndims = sum(a.ndim for a in schema.arrays)
    off = HEADER_SIZE + 4 * ndims
    if len(buf) < off:
        raise PayloadError(f"{schema.key}: truncated shape block")
    dims = struct.unpack_from(f"<{ndims}I", buf, HEADER_SIZE)
    arrays: dict[str, np.ndarray] = {}
    k = 0
    for spec in schema.arrays:
        shape = dims[k:k + spec.ndim]
        k += spec.ndim
        items = math.prod(shape)  # Python ints: np.prod costs µs per call, on every sample
        nbytes = items * spec.dtype.itemsize
        if off + nbytes > len(buf):
            raise PayloadError(f"{schema.key}.{spec.name}: needs {nbytes} bytes, {len(buf) - off} left")
        arrays[spec.name] = np.frombuffer(buf, spec.dtype, items, off).reshape(shape)
        off += nbytes
    if off != len(buf):
        raise PayloadError(f"{schema.key}: {len(buf) - off} trailing bytes")
    first = arrays[schema.arrays[0].name]
    if first.shape[0] != count:
        raise PayloadError(f"{schema.key}: header count {count} != array length {first.shape[0]}")
    return Message(epoch, seq, t_data, t_sent, arrays)


# --- sessions ------------------------------------------------------------------------------------

#: zenoh's runtimes (rx, acceptor, application, network) handed over to its one tx thread, in
#: every appliance: a 1 kHz stream needs no more, and zenoh's default of several threads waking
#: each other per sample (rx-0, rx-1 and net-0 about 1,000 times a second each in the camera)
#: cost a fifth more CPU per received sample (docs/BENCHMARKS.md, "zenoh on one
#: thread"). An explicit ZENOH_RUNTIME in the environment wins; "()" is zenoh's own default.
ZENOH_RUNTIME = "(rx: (handover: tx), acc: (handover: tx), app: (handover: tx), net: (handover: tx))"


def _cell_runtime() -> None:
    """Ask for the cell's runtimes; zenoh reads the variable when its first session opens."""
    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)


def make_config(listen: Sequence[str] | None = None, connect: Sequence[str] = (),
                mode: str = "peer") -> object:
    """A zenoh Config: `mode`, explicit endpoints, multicast scouting off.

    listen=None keeps zenoh's default for the mode (a peer listens on an ephemeral port, so
    gossip can introduce it to others); listen=[] listens nowhere.
    """
    import zenoh

    for ep in [*(listen or ()), *connect]:
        if "/" not in ep:
            raise ValueError(f"zenoh endpoint {ep!r} must look like tcp/127.0.0.1:7447")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    # keep retrying a connect endpoint that is not up yet (the plant may start after us);
    # zenoh's default connect timeout is kept: timeout_ms 0 would stop the retries
    conf.insert_json5("connect/exit_on_failure", "false")
    return conf


def open_session(listen: Sequence[str] | None = None, connect: Sequence[str] = (),
                 mode: str = "peer") -> object:
    """Open a zenoh session for the cell (see make_config)."""
    import zenoh

    _cell_runtime()
    return zenoh.open(make_config(listen, connect, mode))


#: how long the plant's put may wait for room in a link's queue before zenoh drops the message
#: (zenoh's defaults: 1 ms per message, up to 50 ms for a fragmented one such as a 300 kB frame)
PLANT_WAIT_BEFORE_DROP_US = 50
PLANT_WAIT_BEFORE_DROP_FRAGMENTS_US = 500
#: batches queued per link for data priority (zenoh's default 2: less than one frame)
PLANT_DATA_QUEUE_BATCHES = 8


def plant_session(listen: Sequence[str] = (PLANT_ENDPOINT,), connect: Sequence[str] = ()) -> object:
    """The plant's session: it listens where everybody else connects.

    The world never waits for a reader: with zenoh's defaults a frame put could wait up to
    50 ms whenever a subscriber's link was full (a vision PC starved of CPU stops reading), and
    the plant's tick, with every sensor stamp after it, waited too (docs/BENCHMARKS.md, "The
    plant's stalls"). A slow reader now loses frames, as a real camera's saturated link would,
    and the plant keeps its tick.
    """
    import zenoh

    conf = make_config(listen, connect)
    drop = "transport/link/tx/queue/congestion_control/drop/"
    conf.insert_json5(drop + "wait_before_drop", str(PLANT_WAIT_BEFORE_DROP_US))
    conf.insert_json5(drop + "max_wait_before_drop_fragments",
                      str(PLANT_WAIT_BEFORE_DROP_FRAGMENTS_US))
    conf.insert_json5("transport/link/tx/queue/size/data", str(PLANT_DATA_QUEUE_BATCHES))
    _cell_runtime()
    return zenoh.open(conf)


def client_session(connect: Sequence[str] = (PLANT_ENDPOINT,), listen: Sequence[str] | None = None) -> object:
    """Any other appliance's session: connect to the plant."""
    return open_session(listen=listen, connect=connect)


# --- publisher / subscriber ----------------------------------------------------------------------

class BusPublisher:
    """Publishes one key with its schema; owns the sequence number and the epoch.

    ``matching`` says whether any subscriber matches the key right now (zenoh's matching
    status, kept up to date by a matching listener), so a producer can skip building a stream
    nobody reads. ``put`` itself always sends.
    """

    def __init__(self, session: object, key: str, *, express: bool = False) -> None:
        import zenoh

        self.schema = SCHEMAS[key]
        self.key = key
        self.seq = 0
        self.sent_bytes = 0  # payload bytes put so far
        self.epoch = int.from_bytes(os.urandom(4), "little")
        self._pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP,
                                              express=express)
        self._matching: bool | None = None  # None: not tracked yet
        self._listener: object | None = None

    @property
    def matching(self) -> bool:
        """True while at least one subscriber matches this key (tracked from the first read on:
        a listener updates it on zenoh's thread, reading it costs an attribute lookup)."""
        if self._matching is None:
            self._listener = self._pub.declare_matching_listener(self._on_matching)
            if self._matching is None:  # the listener may have reported already
                self._matching = bool(self._pub.matching_status.matching)
        return self._matching

    def _on_matching(self, status: object) -> None:
        self._matching = bool(status.matching)

    def put(self, arrays: Mapping[str, np.ndarray] | Sequence[np.ndarray],
            t_data_ns: int | None = None) -> int:
        """Encode and send; returns the sequence number used."""
        seq = self.seq
        payload = encode(self.schema, arrays, seq=seq, epoch=self.epoch, t_data_ns=t_data_ns)
        self._pub.put(payload)
        self.seq += 1
        self.sent_bytes += len(payload)
        return seq

    def buffer(self, *shapes: tuple[int, ...]) -> PayloadBuffer:
        """A preallocated payload of this key for arrays of at most these shapes."""
        return PayloadBuffer(self.schema, shapes)

    def put_buffer(self, buf: PayloadBuffer, count: int | None = None,
                   t_data_ns: int | None = None) -> int:
        """Send what a producer wrote into ``buf`` (the first ``count`` records of a one-array
        schema, all of it by default); the same bytes as :meth:`put` of those arrays."""
        seq = self.seq
        payload = buf.finish(count, seq=seq, epoch=self.epoch, t_data_ns=t_data_ns)
        self._pub.put(payload)
        self.seq += 1
        self.sent_bytes += len(payload)
        return seq

    def close(self) -> None:
        if self._listener is not None:
            self._listener.undeclare()
        self._pub.undeclare()


class PayloadBuffer:
    """One message of a schema laid out in a preallocated bytearray: ``arrays`` are NumPy views
    at their place in the payload, so a producer (a numba kernel, a renderer) writes its data
    where it is sent from; :meth:`finish` packs the header in place. zenoh copies a payload once
    when it is put, so a full buffer goes out with that one copy and no encode.

    Shapes are the capacity; only the first array of a one-array schema may be sent shorter
    (``count`` records, as events are), the others go out as allocated.
    """

    def __init__(self, schema: Schema, shapes: Sequence[tuple[int, ...]]) -> None:
        if len(shapes) != len(schema.arrays):
            raise ValueError(f"{schema.key}: expected {len(schema.arrays)} shapes, got {len(shapes)}")
        self.schema = schema
        dims: list[int] = []
        for spec, shape in zip(schema.arrays, shapes):
            if len(shape) != spec.ndim:
                raise ValueError(f"{schema.key}.{spec.name}: ndim {len(shape)}, schema says {spec.ndim}")
            dims.extend(int(d) for d in shape)
        self._dims = dims
        self._data_off = HEADER_SIZE + 4 * len(dims)
        sizes = [int(np.prod(shape, dtype=np.int64)) * spec.dtype.itemsize
                 for spec, shape in zip(schema.arrays, shapes)]
        self.raw = bytearray(self._data_off + sum(sizes))
        self._view = memoryview(self.raw)
        self.arrays: list[np.ndarray] = []
        off = self._data_off
        for spec, shape, size in zip(schema.arrays, shapes, sizes):
            self.arrays.append(np.frombuffer(self.raw, spec.dtype, size // spec.dtype.itemsize,
                                             off).reshape(shape))
            off += size
        self._record = schema.arrays[0].dtype.itemsize
        self._shape_fmt = struct.Struct(f"<{len(dims)}I")
        self._shape_fmt.pack_into(self.raw, HEADER_SIZE, *dims)
        self._first = shapes[0][0] if shapes[0] else 1
        self._sid = schema.schema_id
        one_1d = len(schema.arrays) == 1 and schema.arrays[0].ndim == 1
        self._short = struct.Struct(_HEADER.format + "I") if one_1d else None

    def finish(self, count: int | None, *, seq: int, epoch: int,
               t_data_ns: int | None) -> bytes | bytearray:
        """The payload with its header packed: all of it (count None or full), or the first
        ``count`` records of a one-array schema (a copy of that prefix)."""
        sent = now_ns()
        t_data = sent if t_data_ns is None else t_data_ns
        if count is None or count == self._first:
            if self._short is not None:  # the shape word too: a short send left its count
                self._short.pack_into(self.raw, 0, PAYLOAD_MAGIC, PAYLOAD_VERSION, self._sid, 0,
                                      epoch & 0xFFFFFFFF, seq, t_data, sent, self._first,
                                      self._first)
            else:
                _HEADER.pack_into(self.raw, 0, PAYLOAD_MAGIC, PAYLOAD_VERSION, self._sid, 0,
                                  epoch & 0xFFFFFFFF, seq, t_data, sent, self._first)
            return self.raw
        if self._short is None:
            raise ValueError(f"{self.schema.key}: only a one-array 1-D schema is sent short")
        if not 0 <= count <= self._first:
            raise ValueError(f"{self.schema.key}: {count} records, room for {self._first}")
        # header and shape word in one call; the prefix is copied out (every send packs both)
        self._short.pack_into(self.raw, 0, PAYLOAD_MAGIC, PAYLOAD_VERSION, self._sid, 0,
                              epoch & 0xFFFFFFFF, seq, t_data, sent, count, count)
        return bytes(self._view[:self._data_off + count * self._record])


def record_struct(key: str, record_format: str) -> struct.Struct:
    """The whole payload of a one-record message of ``key`` as one struct: header, the shape
    word, the record's fields (``record_format``, e.g. ``"<qdd"`` for ANGLES_DTYPE). The same
    bytes as :func:`encode` of that one record; a receiver can unpack it in one call."""
    schema = SCHEMAS[key]
    if len(schema.arrays) != 1 or schema.arrays[0].ndim != 1:
        raise ValueError(f"{key}: a record struct needs a schema of one 1-D array")
    st = struct.Struct(_HEADER.format + "I" + record_format.lstrip("<"))
    if st.size != HEADER_SIZE + 4 + schema.arrays[0].dtype.itemsize:
        raise ValueError(f"{key}: format {record_format!r} is not {schema.arrays[0].dtype}")
    return st


class RecordPublisher(BusPublisher):
    """Publishes one-record messages of a key whose schema is one 1-D array, from a precompiled
    struct plan: the bytes of :func:`encode` for that one record (a test checks it) in ~1 µs
    instead of ~12, so a node's cycle can afford it. Thread-safe.

    ``record_format``: the record's fields as a struct format (``"<qdd"`` for ANGLES_DTYPE).
    """

    def __init__(self, session: object, key: str, record_format: str, *,
                 express: bool = False) -> None:
        self._st = record_struct(key, record_format)
        self._lock = threading.Lock()
        super().__init__(session, key, express=express)

    def encode(self, *fields: object, t_data_ns: int | None = None,
               t_sent_ns: int | None = None) -> bytes:
        with self._lock:
            seq = self.seq
            self.seq += 1
        return self._st.pack(*_header(self.schema, self.epoch, seq, t_data_ns, t_sent_ns, 1), 1,
                             *fields)

    def put(self, *fields: object, t_data_ns: int | None = None) -> None:  # type: ignore[override]
        self._pub.put(self.encode(*fields, t_data_ns=t_data_ns))


@dataclass
class StreamStats:
    """What a receiver saw of one publisher's stream (counters only; read them any time)."""

    received: int = 0
    gaps: int = 0  # messages missing (sum of jumps forward)
    reorders: int = 0  # messages older than the last one
    restarts: int = 0  # epoch changed: the publisher restarted
    malformed: int = 0
    overflow: int = 0  # dropped locally because the reader did not keep up
    last_seq: int = -1
    epoch: int | None = None
    latencies_ns: list[int] = field(default_factory=list, repr=False)

    def observe(self, msg: Message, recv_ns: int, keep_latency: bool) -> None:
        self.received += 1
        if self.epoch is None:  # joined a running stream: nothing before counts as a gap
            self.epoch, self.last_seq = msg.epoch, msg.seq - 1
        elif msg.epoch != self.epoch:  # the publisher restarted: its new stream starts at 0
            self.restarts += 1
            self.epoch, self.last_seq = msg.epoch, -1
        expected = self.last_seq + 1
        if msg.seq > expected:
            self.gaps += msg.seq - expected
        if msg.seq < expected:
            self.reorders += 1
        else:
            self.last_seq = msg.seq
        if keep_latency:
            self.latencies_ns.append(recv_ns - msg.t_sent_ns)


def subscribe(session: object, key: str, callback: Callable[[object], None]) -> object:
    """A zenoh subscriber whose callback runs on zenoh's own receiving thread.

    zenoh-python by default hands each sample to a Python thread of its own that then runs the
    callback: a third thread woken per sample (the receiver, that thread, and whoever the
    callback wakes), at the event stream's 1 kHz a tenth of a core in the camera node. The
    cell's callbacks are short (decode, append, count: no blocking), so they run where the
    sample arrives (zenoh.handlers.Callback(..., indirect=False)), on a thread state that
    stays (_keep_thread_state).
    """
    import zenoh

    def on_sample(sample: object) -> None:
        if threading.get_ident() not in _KEPT_THREAD_STATES:
            _keep_thread_state()
        callback(sample)

    return session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=False))


#: zenoh threads (threading.get_ident) whose Python thread state is kept for good
_KEPT_THREAD_STATES: set[int] = set()


def _keep_thread_state() -> None:
    """Keep the calling foreign thread's Python thread state after the callback returns.

    zenoh's receiving threads are Rust threads: each callback enters Python through
    PyGILState_Ensure and leaves through PyGILState_Release, which, on a thread with no state
    of its own, creates a thread state and deletes it again. Every time, CPython maps a fresh
    16 KiB frame stack (mmap) and unmaps it (munmap); under mlockall (epl.runtime.realtime)
    the map is populated and locked page by page, and the unmap flushes the TLB of every vCPU
    the process runs on with an interprocessor interrupt, a VM exit each here. In the camera at
    1 kHz that was a fifth of its zenoh thread's time (docs/BENCHMARKS.md, "zenoh callback
    threads"). One more PyGILState_Ensure, never released, keeps the state: the thread's own
    Release then only counts down. One state per zenoh thread (a handful) lives as long as the
    process.
    """
    import ctypes

    ctypes.pythonapi.PyGILState_Ensure.restype = ctypes.c_int
    ctypes.pythonapi.PyGILState_Ensure()
    _KEPT_THREAD_STATES.add(threading.get_ident())


class BusSubscriber:
    """Subscribes one key, decodes it and counts gaps, reorders and malformed payloads.

    With `callback` each decoded Message is handed over on zenoh's thread; without, messages are
    queued (bounded; overflow is counted) for recv()/drain().
    """

    def __init__(self, session: object, key: str, callback: Callable[[Message], None] | None = None,
                 *, maxsize: int = 10000, keep_latency: bool = False) -> None:
        self.schema = SCHEMAS[key]
        self.key = key
        self.stats = StreamStats()
        self._callback = callback
        self._keep_latency = keep_latency
        self._queue: queue.Queue[Message] = queue.Queue(maxsize)
        self._lock = threading.Lock()
        self._sub = subscribe(session, key, self._on_sample)

    def _on_sample(self, sample: object) -> None:
        recv = now_ns()
        try:
            msg = decode(self.schema, sample.payload.to_bytes())
        except PayloadError:
            with self._lock:
                self.stats.malformed += 1
            return
        with self._lock:
            self.stats.observe(msg, recv, self._keep_latency)
        if self._callback is not None:
            self._callback(msg)
            return
        try:
            self._queue.put_nowait(msg)
        except queue.Full:
            with self._lock:
                self.stats.overflow += 1

    def recv(self, timeout: float | None = None) -> Message | None:
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def drain(self) -> list[Message]:
        out = []
        while True:
            try:
                out.append(self._queue.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        self._sub.undeclare()
