"""The plant's inputs polled from zenoh channels: newest angles and outputs, every button press,
counts from sequence numbers, the generic layout and malformed payloads."""
from __future__ import annotations

import contextlib
import time

import numpy as np
import pytest

from appliances.common import bus
from appliances.plant.inputs import PolledInputs

@contextlib.contextmanager
def _wired(endpoint: str):
    """The plant's PolledInputs on one session; the other session with the drive's, the I/O
    node's and a user's publishers on it."""
    a = bus.open_session(listen=[endpoint])
    b = bus.open_session(listen=[], connect=[endpoint])
    try:
        inp = PolledInputs(a)
        yield (inp, b, bus.RecordPublisher(b, bus.Key.ANGLES, "<qdd"),
               bus.RecordPublisher(b, bus.Key.OUTPUTS, "<qBB"),
               bus.BusPublisher(b, bus.Key.BUTTON_CMD))
        inp.close()
    finally:
        b.close()
        a.close()



def _wait(fn, timeout: float = 20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = fn()
        if got:
            return got
        time.sleep(0.02)
    return None


@pytest.mark.timeout(90)
def test_polled_inputs(endpoint: str) -> None:
    with _wired(endpoint) as (inp, b, angles, outputs, cmds):
        assert inp.angles() is None and inp.outputs() is None and inp.buttons() == []
        assert _wait(lambda: angles.matching and outputs.matching and cmds.matching)
        # the drive's stream: only the newest is taken, all are counted
        angles.put(1, 0.5, 0.25)  # matching: the route is there, one put arrives
        assert _wait(lambda: inp.angles()) == (0.5, 0.25)
        n0 = inp.stats.angles_received
        for k in range(5):
            angles.put(k, 1.0 + k, 2.0)
        assert _wait(lambda: inp.angles() == (5.0, 2.0))  # whatever was overtaken on the way
        assert inp.stats.angles_received == n0 + 5 and inp.stats.angles_taken <= n0 + 5
        angles.put(9, float("nan"), 1.0)  # not a position: counted, not applied
        assert _wait(lambda: inp.stats.angles_received == n0 + 6 or inp.angles()) is True
        assert inp.angles() is None
        # the generic layout (several records) and a malformed payload
        rec = np.zeros(3, bus.OUTPUTS_DTYPE)
        rec["valves"], rec["light"] = [1, 2, 0x30], [0, 0, 1]
        bus.BusPublisher(b, bus.Key.OUTPUTS).put([rec])
        assert _wait(lambda: inp.outputs()) == (0x30, True)
        b.put(bus.Key.OUTPUTS, b"garbage")
        assert _wait(lambda: (inp.outputs(), inp.stats.malformed)[1]) == 1
        # button presses: every one, in order; invalid ones counted
        cmd = np.zeros(3, bus.BUTTON_CMD_DTYPE)
        cmd["button"], cmd["pressed"] = [bus.Button.ESTOP_ROBOT, 7, bus.Button.RESET], [1, 1, 0]
        cmds.put([cmd])
        assert _wait(lambda: inp.buttons()) == [(int(bus.Button.ESTOP_ROBOT), True),
                                               (int(bus.Button.RESET), False)]
        assert (inp.stats.button_cmds, inp.stats.bad_button_cmds) == (2, 1)


class _Recorder:
    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def set_outputs(self, valves: int, light: bool) -> None:
        self.calls.append(("outputs", valves, light))

    def set_angles(self, m1: float, m2: float) -> None:
        self.calls.append(("angles", m1, m2))

    def set_button(self, button: bus.Button, pressed: bool) -> None:
        self.calls.append(("button", int(button), pressed))


@pytest.mark.timeout(60)
def test_apply_hands_everything_to_the_plant(endpoint: str) -> None:
    with _wired(endpoint) as (inp, b, angles, outputs, cmds):
        assert _wait(lambda: angles.matching and outputs.matching and cmds.matching)
        plant = _Recorder()
        assert inp.apply(plant) is False and plant.calls == []
        outputs.put(1, 0x11, 1)
        angles.put(2, 0.5, 0.75)
        cmd = np.zeros(2, bus.BUTTON_CMD_DTYPE)
        cmd["button"], cmd["pressed"] = [bus.Button.RESET, bus.Button.RESET], [1, 0]
        cmds.put([cmd])
        came = []
        assert _wait(lambda: (came.append(inp.apply(plant)), len(plant.calls) >= 4)[1])
        assert True in came
        assert ("outputs", 0x11, True) in plant.calls and ("angles", 0.5, 0.75) in plant.calls
        assert [c for c in plant.calls if c[0] == "button"] == [
            ("button", int(bus.Button.RESET), True), ("button", int(bus.Button.RESET), False)]
