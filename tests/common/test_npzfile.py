"""Archives written in small pieces (appliances/common/npzfile.py): every write() the kernel
sees is at most the chunk, and what is written reads back as np.savez / np.save wrote it."""
from __future__ import annotations

import numpy as np
import pytest

from appliances.common import npzfile
from appliances.common.npzfile import PacedFile, save_npy, save_npz


class _Spy(PacedFile):
    """Records the size of every piece handed to the kernel."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.pieces: list[int] = []

    def _write_piece(self, piece):
        self.pieces.append(len(piece))
        return super()._write_piece(piece)


def test_a_large_buffer_reaches_the_kernel_in_chunks(tmp_path):
    data = np.arange(300_000, dtype=np.int64)  # 2.4 MB in one write() call
    with _Spy(tmp_path / "x.bin", chunk=64 * 1024) as f:
        assert f.write(data) == data.nbytes
    assert max(f.pieces) == 64 * 1024
    assert sum(f.pieces) == data.nbytes
    assert len(f.pieces) == -(-data.nbytes // (64 * 1024))
    assert np.array_equal(np.fromfile(tmp_path / "x.bin", dtype=np.int64), data)


def test_savez_through_the_paced_file_never_writes_more_than_a_chunk(tmp_path, monkeypatch):
    spies: list[_Spy] = []

    def spy(path, chunk=npzfile.WRITE_CHUNK):
        s = _Spy(path, chunk)
        spies.append(s)
        return s

    monkeypatch.setattr(npzfile, "PacedFile", spy)
    truth = np.zeros(3_000_000, dtype=[("t", "<i8"), ("x", "<f4")])  # 36 MB: NumPy's 16 MiB pieces
    save_npz(tmp_path / "score.npz", truth=truth)
    assert max(spies[0].pieces) <= npzfile.WRITE_CHUNK
    with np.load(tmp_path / "score.npz") as z:
        assert np.array_equal(z["truth"], truth)


@pytest.mark.parametrize("compressed", [False, True])
def test_save_npz_reads_back_and_keeps_the_name(tmp_path, compressed):
    a, b = np.arange(10), np.linspace(0, 1, 7)
    path = tmp_path / "run.latency.npz"
    save_npz(path, compressed=compressed, t_ns=a, y=b)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.latency.npz"]
    with np.load(path) as z:
        assert np.array_equal(z["t_ns"], a) and np.array_equal(z["y"], b)


def test_save_npy_is_paced_too_and_reads_back(tmp_path, monkeypatch):
    # NumPy writes a real file object with one tofile() call: PacedFile must not look like one
    spies: list[_Spy] = []
    monkeypatch.setattr(npzfile, "PacedFile", lambda path: spies.append(_Spy(path)) or spies[-1])
    ev = np.zeros(400_000, dtype=[("t", "<i8"), ("x", "<u2")])  # 4 MB
    ev["t"] = np.arange(len(ev))
    save_npy(tmp_path / "ev.npy", ev)
    assert max(spies[0].pieces) <= npzfile.WRITE_CHUNK
    assert sum(spies[0].pieces) == (tmp_path / "ev.npy").stat().st_size
    assert np.array_equal(np.load(tmp_path / "ev.npy"), ev)


def test_a_bad_chunk_is_refused(tmp_path):
    with pytest.raises(ValueError, match="chunk"):
        PacedFile(tmp_path / "x.bin", chunk=0)
