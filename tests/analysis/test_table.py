"""The vectorised checks of the hot pass agree with the codec on every cyclic frame."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from epl import frames as F
from epltools.analysis.table import hot_valid

_near = st.one_of(st.integers(0, 0xFFFF), st.integers(0, 40), st.integers(1480, 1500))


@st.composite
def cyclic_frames(draw) -> bytes:
    """Frames near the edges the codec checks: lengths, Size, NetTime ns, RequestedServiceID."""
    mt = draw(st.sampled_from([0x01, 0x03, 0x04, 0x05, 0x81, 0x84, 0x02, 0x0D]))
    n = draw(st.one_of(st.integers(0, 30), st.integers(40, 80)))
    body = bytearray(draw(st.binary(min_size=n, max_size=n)))
    if n >= 1:
        body[0] = mt
    if n >= 10 and draw(st.booleans()):
        size = draw(_near)
        body[8:10] = size.to_bytes(2, "little")
    if n >= 14 and draw(st.booleans()):
        ns = draw(st.sampled_from([0, 999_999_999, 1_000_000_000, 0xFFFFFFFF]))
        body[10:14] = ns.to_bytes(4, "little")
    if n >= 7 and draw(st.booleans()):
        body[6] = draw(st.sampled_from([0, 1, 2, 3, 4, 0x7F, 0xFF]))
    return bytes(body)


def _decodes(data: bytes) -> bool:
    try:
        F.decode(data)
    except F.DecodeError:
        return False
    return True


@settings(max_examples=300, deadline=None, database=None)
@given(st.lists(cyclic_frames(), min_size=1, max_size=4))
def test_hot_checks_match_the_codec(frames):
    raw = b"".join(frames)
    buf = np.frombuffer(raw, dtype=np.uint8) if raw else np.zeros(1, np.uint8)
    length = np.array([len(f) for f in frames], dtype=np.int64)
    off = np.concatenate(([0], np.cumsum(length)[:-1])).astype(np.int64)
    mt = np.array([f[0] & 0x7F if len(f) >= 3 else -1 for f in frames])
    got = hot_valid(buf, off, length, mt)
    for f, ok in zip(frames, got):
        assert ok == _decodes(f), f.hex()


def test_real_frames_pass():
    frames = [F.encode(x) for x in (
        F.SoC(net_time=1_700_000_000_999_999_999, relative_time=5),
        F.PReq(3, payload=bytes(F.MAX_PDO_PAYLOAD)), F.PRes(1, nmt_status=0xFD, payload=b"x"),
        F.SoA(nmt_status=0x6D, requested_service_id=0xFF, requested_service_target=2))]
    raw = b"".join(frames)
    length = np.array([len(f) for f in frames])
    off = np.concatenate(([0], np.cumsum(length)[:-1]))
    mt = np.array([f[0] for f in frames])
    assert hot_valid(np.frombuffer(raw, np.uint8), off, length, mt).all()
