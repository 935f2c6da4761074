"""Safety relay (stop category 0, manual reset): every press / release / reset sequence."""
from __future__ import annotations

import itertools

import pytest

from appliances.cn_io.io_image import RELAY_CLOSED_BIT, InputImage, OutputImage, pack_inputs
from appliances.cn_io.process_data import RelayState
from appliances.cn_io.safety import SafetyRelay, gate_outputs

DT = 0.001
RUN, STOPPED, AWAIT = RelayState.RUN, RelayState.STOPPED, RelayState.AWAIT_RESET


def feed(relay: SafetyRelay, seq: list[tuple[bool, bool, bool]]) -> list[RelayState]:
    """Steps (cabinet pressed, robot pressed, reset pressed) and returns the states."""
    return [relay.step(DT, pack_inputs(c, r, k)).state for c, r, k in seq]


def running() -> SafetyRelay:
    relay = SafetyRelay()
    assert feed(relay, [(False, False, False), (False, False, True), (False, False, False)])[-1] is RUN
    return relay


OK, CAB, ROB, BOTH = (False, False), (True, False), (False, True), (True, True)


def s(stops: tuple[bool, bool], reset: bool = False) -> tuple[bool, bool, bool]:
    return (*stops, reset)


def test_power_up_open_until_reset() -> None:
    relay = SafetyRelay()
    out = relay.step(DT, pack_inputs(False, False, False))
    assert out.state is AWAIT and not out.closed and out.sto
    out = relay.step(DT, pack_inputs(False, False, True))
    assert out.state is RUN and out.closed and not out.sto
    assert out.input_byte & RELAY_CLOSED_BIT


def test_reset_held_through_power_up_is_not_an_edge() -> None:
    relay = SafetyRelay()
    assert feed(relay, [s(OK, True)] * 5) == [AWAIT] * 5
    assert feed(relay, [s(OK), s(OK, True)]) == [AWAIT, RUN]


@pytest.mark.parametrize("stops", [CAB, ROB, BOTH])
def test_either_stop_opens_in_the_same_step(stops: tuple[bool, bool]) -> None:
    relay = running()
    out = relay.step(DT, pack_inputs(*stops, False))
    assert out.state is STOPPED and out.sto and not out.closed
    assert relay.counters.trips == 1
    assert "pressed" in relay.events[-1].cause


@pytest.mark.parametrize("stops", [CAB, ROB, BOTH])
def test_release_without_reset_stays_open(stops: tuple[bool, bool]) -> None:
    relay = running()
    assert feed(relay, [s(stops), s(OK), s(OK), s(OK)]) == [STOPPED, AWAIT, AWAIT, AWAIT]


@pytest.mark.parametrize("stops", [CAB, ROB, BOTH])
def test_reset_while_still_pressed_stays_open(stops: tuple[bool, bool]) -> None:
    relay = running()
    states = feed(relay, [s(stops), s(stops, True), s(stops), s(stops, True), s(stops)])
    assert states == [STOPPED] * 5
    assert relay.counters.resets_refused == 2


def test_reset_held_while_released_does_not_restart() -> None:
    relay = running()
    # press, press reset, release the stop with reset still held: no edge after the release
    states = feed(relay, [s(CAB), s(CAB, True), s(OK, True), s(OK, True), s(OK)])
    assert states == [STOPPED, STOPPED, AWAIT, AWAIT, AWAIT]
    assert feed(relay, [s(OK, True)]) == [RUN]  # a fresh press after the release does


def test_reset_in_the_same_step_as_the_release_is_not_taken() -> None:
    relay = running()
    assert feed(relay, [s(ROB), s(OK, True), s(OK)]) == [STOPPED, AWAIT, AWAIT]


def test_one_stop_released_other_still_pressed_stays_stopped() -> None:
    relay = running()
    states = feed(relay, [s(BOTH), s(CAB), s(CAB, True), s(OK), s(OK, True)])
    assert states == [STOPPED, STOPPED, STOPPED, AWAIT, RUN]


def test_press_while_awaiting_reset_goes_back_to_stopped() -> None:
    relay = running()
    assert feed(relay, [s(CAB), s(OK), s(ROB), s(OK), s(OK, True)]) == [STOPPED, AWAIT, STOPPED, AWAIT, RUN]
    assert relay.counters.trips == 1 and relay.counters.resets == 2


def test_exhaustive_sequences_never_run_without_released_stops_and_a_later_edge() -> None:
    """Over every 5-step sequence of the three contacts, RUN holds exactly when the model says:
    both released now and, since the last press, a reset edge that came after the release."""
    steps = list(itertools.product([False, True], repeat=3))
    for seq in itertools.product(steps, repeat=4):
        relay = running()
        armed_after_release = True  # running(): reset given after release
        released_before = True
        prev_reset = False
        for cab, rob, reset in seq:
            out = relay.step(DT, pack_inputs(cab, rob, reset))
            released = not (cab or rob)
            edge = reset and not prev_reset
            if not released:
                armed_after_release = False
            elif edge and released_before:
                armed_after_release = True
            prev_reset, released_before = reset, released
            assert out.closed == (released and armed_after_release), seq
            assert out.sto == (not out.closed)


def test_wire_break_reads_as_pressed() -> None:
    relay = running()
    out = relay.step(DT, 0x00)  # both NC channels lost
    assert out.state is STOPPED


def test_gate_closes_valves_but_not_the_light() -> None:
    word = OutputImage((True,) * 8, light=True).word
    assert gate_outputs(word, True) == word
    gated = OutputImage.from_word(gate_outputs(word, False))
    assert gated.valves == (False,) * 8 and gated.light
    assert InputImage.from_byte(SafetyRelay().step(DT, pack_inputs(True, False, False)).input_byte) \
        == InputImage(estop_cabinet=True)
