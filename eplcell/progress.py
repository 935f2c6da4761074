"""A progress bar on stderr for long offline commands (`eplcell ldsi`, `eplcell track`): shown
only for inputs of at least ``min_bytes``, fed by the workers' ``progress(advance, total)``
callbacks, closed whatever happens."""
from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterator

import click

#: inputs smaller than this finish before a bar would help
PROGRESS_BYTES = 8 << 20


@contextlib.contextmanager
def progress_bar(path: str, label: str, min_bytes: int | None = None
                 ) -> Iterator[Callable[[int, int], None]]:
    """``with progress_bar(input, "filtering") as progress: work(..., progress=progress)``."""
    bar = None
    show = os.path.getsize(path) >= (PROGRESS_BYTES if min_bytes is None else min_bytes)

    def progress(advance: int, total: int) -> None:
        nonlocal bar
        if not show:
            return
        if bar is None:
            bar = click.progressbar(length=total, label=label, file=sys.stderr)
            bar.__enter__()
        bar.update(advance)

    try:
        yield progress
    finally:
        if bar is not None:
            bar.__exit__(None, None, None)
