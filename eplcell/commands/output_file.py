"""The type of a command's output-file option: checked where the command starts, not where it
ends, so that a run, a recording or a capture is not lost to a folder that cannot take it."""
from __future__ import annotations

import os
from pathlib import Path

import click


class OutputFile(click.Path):
    """A file to write: not a folder; its folder is made if missing (`eplcell compare` gives
    `up` a report inside the run folder that `up` is about to make) and must be writable."""

    name = "file"

    def __init__(self) -> None:
        super().__init__(dir_okay=False)

    def convert(self, value, param, ctx):
        path = super().convert(value, param, ctx)
        folder = Path(os.fsdecode(path)).parent
        if folder.exists() and not folder.is_dir():
            self.fail(f"{folder}: not a folder", param, ctx)
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            self.fail(f"{folder}: cannot make the folder ({exc.strerror or exc})", param, ctx)
        if not os.access(folder, os.W_OK | os.X_OK):
            self.fail(f"{folder}: no permission to write there", param, ctx)
        return path
