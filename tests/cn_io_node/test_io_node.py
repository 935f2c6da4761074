"""The I/O CN over an in-memory segment: paths as valve sequences, E-stop, reset, comm loss."""
from __future__ import annotations

import threading
import time

import pytest

from appliances.cn_io import process_data as pd
from appliances.cn_io.io_image import ESTOP_ROBOT_OK_BIT, RELAY_CLOSED_BIT
from appliances.cn_io.paths import ValveSequencer
from appliances.cn_io.process_data import RelayState
from epl.clock import now_ns
from tests.cn_drive_node.memseg import MemorySegment

pytestmark = pytest.mark.timeout(40)


class Buttons:
    """The plant's button samples at 10 Hz (and at once on a change), on a thread."""

    def __init__(self, seg: MemorySegment) -> None:
        self.chain = seg.io.chain
        self.state = [False, False, False]
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def set(self, i: int, pressed: bool) -> None:
        self.state[i] = pressed
        self.chain.feed_buttons(*self.state, now_ns())

    def _run(self) -> None:
        while not self._stop.wait(0.1):
            self.chain.feed_buttons(*self.state, now_ns())

    def __enter__(self) -> "Buttons":
        self.chain.feed_buttons(*self.state, now_ns())
        self._t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._t.join(1)


def _running(seg: MemorySegment) -> bool:
    return seg.operational() and seg.panel.samples and \
        seg.panel.samples[-1].relay == RelayState.RUN


def _start(seg: MemorySegment) -> None:
    seg.wait(seg.operational, 15, "CN 3 OPERATIONAL")
    seg.panel.pulse_reset()  # manual start of the relay, acknowledged from the HMI
    seg.wait(lambda: _running(seg), 5, "relay closed")
    seg.wait(lambda: not seg.panel.reset_pending, 2, "reset bit low again")


def test_layout_sizes_and_io_image_first() -> None:
    from epl.pdo import RxPdo, TxPdo

    od = pd.object_dictionary()
    assert RxPdo(od, 0).size == 5 and TxPdo(od, 0).size == 17
    assert [v.name for v in pd.LAYOUT.rpdo[:2]] == ["WriteOutput8Bit1_U8", "WriteOutput8Bit2_U8"]
    assert pd.LAYOUT.tpdo[0].name == "ReadInput8Bit1_U8"


@pytest.mark.parametrize("path,speed", [(2, 2), (3, 2)])
def test_path_selection_runs_the_valve_sequence_on_the_node(path: int, speed: int) -> None:
    with MemorySegment(drive=False) as seg, Buttons(seg):
        _start(seg)
        n0 = len(seg.outputs_log)
        seg.panel.path, seg.panel.speed = path, speed
        seq = ValveSequencer(pd.PATH_NAMES[path], pd.SPEED_NAMES[speed])
        time.sleep(seq.cycle_s * 2.2)
        log = seg.outputs_log[n0:]
        # what went to the plant: the path's jets in its order, each open for on_s
        changes = [e for i, e in enumerate(log) if i == 0 or e[1] != log[i - 1][1]]
        opened = [(t, v) for t, v, _ in changes if v]
        expected = [s.valves for s in seq.path.cycle[seq.speed]]
        got = [v for _, v in opened]
        assert len(got) >= 3 and set(got) <= set(expected)
        for a, b in zip(got, got[1:]):
            assert expected.index(b) == (expected.index(a) + 1) % len(expected)
        on_s = seq.path.cycle[seq.speed][0].on_s
        edges = [(t, v) for t, v, _ in changes]
        pulses = [(t1 - t0) / 1e9 for (t0, v0), (t1, v1) in zip(edges, edges[1:])
                  if v0 and not v1]
        # a pulse's length is the step's on_s: the median to a few cycles; a single pulse
        # may be stretched by a descheduled thread on a busy host, within 0.1 s
        assert pulses and abs(sorted(pulses)[len(pulses) // 2] - on_s) < 0.01
        assert all(abs(p - on_s) < 0.1 for p in pulses), pulses
        # the panel saw it in the PRes as well
        samples = list(seg.panel.samples)
        assert {s.io_out for s in samples[-400:]} >= {0, *expected}
        assert samples[-1].path == path


def test_loop_starts_with_its_prelude() -> None:
    with MemorySegment(drive=False) as seg, Buttons(seg):
        _start(seg)
        n0 = len(seg.outputs_log)
        seg.panel.path, seg.panel.speed = 1, 1
        seg.wait(lambda: any(v for _, v, _ in seg.outputs_log[n0:]), 2, "a valve opened")
        first = next(v for _, v, _ in seg.outputs_log[n0:] if v)
        assert first == 1 << 7  # the mid-far jet brings the ball to the near wall first


def test_estop_closes_valves_opens_relay_and_restart_needs_release_and_reset() -> None:
    with MemorySegment(drive=False) as seg, Buttons(seg) as buttons:
        _start(seg)
        seg.panel.path, seg.panel.speed = 3, 2
        seg.wait(lambda: seg.io.outputs.actual & 0xFF, 3, "valves open")
        wires = len(seg.wire_log)
        buttons.set(1, True)  # E-stop robot
        # in that same call (the relay's hard wiring, no cycle): valves off, wire open
        assert seg.io.outputs.actual & 0xFF == 0
        assert seg.outputs_log[-1][1] == 0
        assert seg.wire_log[-1][1] is False and len(seg.wire_log) > wires
        seg.wait(lambda: seg.panel.samples[-1].relay == RelayState.STOPPED, 1, "PRes shows it")
        s = seg.panel.samples[-1]
        assert not s.io_in & ESTOP_ROBOT_OK_BIT and not s.io_in & RELAY_CLOSED_BIT
        assert s.io_out == 0
        # reset while pressed: refused
        seg.panel.pulse_reset()
        time.sleep(0.3)
        assert seg.io.chain.relay.counters.resets_refused >= 1
        assert seg.panel.samples[-1].relay == RelayState.STOPPED
        assert seg.io.outputs.actual & 0xFF == 0
        # released: still open until a reset edge
        buttons.set(1, False)
        time.sleep(0.3)
        assert seg.panel.samples[-1].relay == RelayState.AWAIT_RESET
        assert all(v == 0 for _, v, _ in seg.outputs_log[-3:])
        # the reset button (not the HMI) this time
        buttons.set(2, True)
        buttons.set(2, False)
        seg.wait(lambda: seg.panel.samples[-1].relay == RelayState.RUN, 1, "relay closed again")
        seg.wait(lambda: seg.io.outputs.actual & 0xFF, 3, "the path runs again")
        assert seg.wire_log[-1][1] is True
        assert seg.io.chain.relay.counters.trips == 1


def test_silent_buttons_read_as_pressed_and_bad_commands_are_counted() -> None:
    with MemorySegment(drive=False) as seg:
        seg.wait(seg.operational, 15, "CN 3 OPERATIONAL")
        seg.panel.pulse_reset()
        time.sleep(0.3)
        s = seg.panel.samples[-1]
        assert s.relay == RelayState.STOPPED and s.io_flags & pd.FLAG_BUTTONS_STALE
        seg.panel.path = 9  # out of range: ignored, flagged, counted
        time.sleep(0.1)
        assert seg.panel.samples[-1].io_flags & pd.FLAG_BAD_COMMAND
        assert seg.io.program.stats.bad_commands > 0 and seg.io.program.path == 0


def test_comm_loss_puts_the_valves_in_their_safe_state() -> None:
    from epl.transport.memory import Fault, FaultAction, MemoryHub

    hub = MemoryHub()
    with MemorySegment(drive=False, hub=hub) as seg, Buttons(seg):
        _start(seg)
        seg.panel.manual = 0x01
        seg.wait(lambda: seg.io.outputs.actual & 0xFF == 0x01, 2, "manual valve 1")
        hub.add_fault(Fault(FaultAction.DROP, lambda c: c.receiver == 3))
        seg.wait(lambda: seg.io.outputs.actual & 0xFF == 0, 2, "valves off")
        assert seg.io.program.stats.comm_timeouts == 1
        assert seg.io.outputs.actual & 0x100  # the light is not part of the safe state


def test_a_path_chosen_before_the_reset_starts_with_its_prelude_when_the_relay_closes() -> None:
    # the cell selects its path at boot, before the operator's reset: the sequence must not
    # run on with its valves cut off (the prelude lost, the ball left at the table centre)
    with MemorySegment(drive=False) as seg, Buttons(seg):
        seg.wait(seg.operational, 15, "CN 3 OPERATIONAL")
        seg.panel.path, seg.panel.speed = 1, 1
        time.sleep(2.5)  # longer than the loop's 2 s prelude
        assert all(v == 0 for _, v, _ in seg.outputs_log)  # relay open: no supply
        starts = seg.io.program.stats.path_starts
        n0 = len(seg.outputs_log)
        seg.panel.pulse_reset()
        seg.wait(lambda: any(v for _, v, _ in seg.outputs_log[n0:]), 3, "a valve opened")
        first = next(v for _, v, _ in seg.outputs_log[n0:] if v)
        assert first == 1 << 7  # the prelude's mid-far jet, not a step of the loop
        assert seg.io.program.stats.path_starts == starts + 1
