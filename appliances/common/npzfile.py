"""NumPy files written in small pieces, so that writing them does not stall the cycle.

This machine's kernel is built without kernel preemption (PREEMPT_NONE): a task in a system call
keeps its core until the call returns or reaches a preemption point, even against a SCHED_FIFO
node woken on that core. Copying one large buffer into the page cache is such a call: NumPy
writes an array in pieces of 16 MiB (~20-40 ms in the kernel each), and the MN, waiting on that
core for a PRes, counted every CN lost. Measured (docs/BENCHMARKS.md, "Large writes beside the
cycle"): 200 MiB written by `dd` beside a 1 ms cell with `--rt` dropped the CNs 5 times in
1 MiB pieces and 7 times in 16 MiB pieces, never in 64 KiB pieces. The scorer's hour of truth
(194 MB) written at the end of a run dropped them 8 times. So every archive the cell writes while
it runs goes through `save_npz` / `save_npy`, one write() of at most WRITE_CHUNK bytes at a time.
"""
from __future__ import annotations

import io
import os
from typing import Any

import numpy as np

#: the most one write() system call hands the kernel (64 KiB: ~0.1-0.2 ms of copying here)
WRITE_CHUNK = 64 * 1024


class PacedFile(io.RawIOBase):
    """A new binary file (created or truncated) whose writes reach the kernel WRITE_CHUNK bytes
    at a time; seekable, as zipfile needs.

    Not an io.FileIO: NumPy hands a FileIO (or a buffered file) to ``ndarray.tofile``, one
    write() of the whole array, and would bypass the pacing."""

    def __init__(self, path: str | os.PathLike, chunk: int = WRITE_CHUNK) -> None:
        if chunk <= 0:
            raise ValueError("chunk must be > 0")
        super().__init__()
        self.chunk = chunk
        self.name = os.fspath(path)
        self._fd = os.open(self.name, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o666)

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def fileno(self) -> int:
        return self._fd

    def tell(self) -> int:
        return os.lseek(self._fd, 0, os.SEEK_CUR)

    def seek(self, pos: int, whence: int = os.SEEK_SET) -> int:
        return os.lseek(self._fd, pos, whence)

    def write(self, data: Any) -> int:
        view = memoryview(data).cast("B")
        done = 0
        while done < len(view):
            done += self._write_piece(view[done:done + self.chunk])
        return done

    def _write_piece(self, piece: memoryview) -> int:
        return os.write(self._fd, piece)

    def close(self) -> None:
        if not self.closed:
            try:
                os.close(self._fd)
            finally:
                super().close()


def save_npz(path: str | os.PathLike, *, compressed: bool = False, **arrays: Any) -> None:
    """np.savez / np.savez_compressed into ``path`` (its name as given), in small writes."""
    with PacedFile(path) as f:
        (np.savez_compressed if compressed else np.savez)(f, **arrays)


def save_npy(path: str | os.PathLike, array: Any) -> None:
    """np.save into ``path`` (its name as given), in small writes."""
    with PacedFile(path) as f:
        np.save(f, array)
