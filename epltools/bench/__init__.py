"""Benchmarks (`eplcell bench codec|transport|pdo|latency|drive|plant|vision|panel`): the stack's
parts, and the appliances' where a benchmark spans several of them (a drive step beside the
panel's IK and the I/O node's safety relay; the plant driven by the I/O node's sequencer; the
vision PC against the panel's Modbus server). They sit here, not in an appliance, so that no
appliance imports another."""

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def gc_paused() -> Iterator[None]:
    """The garbage collector off while timed code runs, as a cycle task runs (its pauses are
    the host's, not the code's); back as it was afterwards."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()
