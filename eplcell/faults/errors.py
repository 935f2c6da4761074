"""The one error of the fault package."""
from __future__ import annotations


class FaultError(RuntimeError):
    """A fault that cannot be injected or undone here; the message is one line for the CLI."""
