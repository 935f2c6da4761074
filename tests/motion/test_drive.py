"""The 2-axis drive: CiA 402 over controlword/statusword, homing, faults, lost commands, STO."""
from __future__ import annotations

import math

import pytest

from appliances.common import cia402
from appliances.common.cia402 import SW, ErrorCode, ModeOfOperation, State
from appliances.cn_drive.drive import AxisCommand, Drive, DriveConfig, DriveInputs, DriveOutputs
from appliances.cn_drive.process_data import from_units, to_units

DT = 0.001
PP, HOMING = int(ModeOfOperation.PROFILE_POSITION), int(ModeOfOperation.HOMING)


class Cell:
    """Drives a Drive the way an MN would: both axes get the same controlword unless told."""

    def __init__(self, drive: Drive | None = None) -> None:
        self.drive = drive or Drive()
        self.out: DriveOutputs | None = None

    def step(self, cw: int | tuple[int, int] = 0x0F, target: tuple[float, float] | None = None,
             mode: int = PP, valid: bool = True, sto: bool = False, n: int = 1,
             blocked: tuple[bool, bool] = (False, False)) -> DriveOutputs:
        cws = cw if isinstance(cw, tuple) else (cw, cw)
        if target is None:  # hold: command the current position
            target = self.positions() if self.out else (0.0, 0.0)
        cmd = DriveInputs(valid, (AxisCommand(cws[0], mode, target[0]),
                                  AxisCommand(cws[1], mode, target[1])), sto, blocked)
        for _ in range(n):
            self.out = self.drive.step(DT, cmd)
        return self.out

    def positions(self) -> tuple[float, float]:
        assert self.out is not None
        return (self.out.axes[0].position, self.out.axes[1].position)

    def states(self) -> tuple[State, State]:
        assert self.out is not None
        return tuple(cia402.decode_state(a.statusword) for a in self.out.axes)  # type: ignore[return-value]

    def enable(self) -> None:
        for cw in (0x06, 0x07, 0x0F):
            self.step(cw)
        assert self.states() == (State.OPERATION_ENABLED,) * 2

    def home(self) -> None:
        self.step(0x0F, mode=HOMING)
        self.step(0x1F, mode=HOMING)
        self.step(0x0F, mode=PP)


def _state_of(out: DriveOutputs, axis: int = 0) -> State:
    return cia402.decode_state(out.axes[axis].statusword)


def test_power_up_and_enable_sequence_statuswords() -> None:
    c = Cell()
    seen = []
    for cw in (0x00, 0x06, 0x07, 0x0F):
        out = c.step(cw)
        seen.append(out.axes[0].statusword & 0x6F)
    assert seen == [0x40, 0x21, 0x23, 0x27]
    sw = c.out.axes[0].statusword
    assert sw & SW.VOLTAGE_ENABLED and sw & SW.REMOTE and sw & SW.QUICK_STOP
    assert [e.transition for e in c.drive.events if e.axis == 0] == [1, 2, 3, 4]


def test_drive_walks_the_state_diagram() -> None:
    """Every command-driven transition reached through controlwords, in the drive itself."""
    c = Cell()
    path = [  # (controlword, expected state after it)
        (0x00, State.SWITCH_ON_DISABLED), (0x0F, State.SWITCH_ON_DISABLED),  # illegal: stays
        (0x07, State.SWITCH_ON_DISABLED),  # switch on from SOD: illegal
        (0x06, State.READY_TO_SWITCH_ON),  # 2
        (0x02, State.SWITCH_ON_DISABLED),  # 7 (quick stop)
        (0x06, State.READY_TO_SWITCH_ON), (0x00, State.SWITCH_ON_DISABLED),  # 2, 7
        (0x06, State.READY_TO_SWITCH_ON), (0x07, State.SWITCHED_ON),  # 2, 3
        (0x06, State.READY_TO_SWITCH_ON), (0x07, State.SWITCHED_ON),  # 6, 3
        (0x00, State.SWITCH_ON_DISABLED),  # 10
        (0x06, State.READY_TO_SWITCH_ON), (0x07, State.SWITCHED_ON), (0x02, State.SWITCH_ON_DISABLED),
        (0x06, State.READY_TO_SWITCH_ON), (0x0F, State.SWITCHED_ON),  # 3 via "switch on + enable"
        (0x0F, State.OPERATION_ENABLED),  # 4
        (0x07, State.SWITCHED_ON),  # 5 (disable operation)
        (0x0F, State.OPERATION_ENABLED), (0x06, State.READY_TO_SWITCH_ON),  # 4, 8
        (0x07, State.SWITCHED_ON), (0x0F, State.OPERATION_ENABLED), (0x00, State.SWITCH_ON_DISABLED),
        (0x80, State.SWITCH_ON_DISABLED),  # fault reset without a fault: nothing
    ]
    for cw, expected in path:
        c.step(cw)
        assert c.states() == (expected, expected), f"after 0x{cw:02X}"
    numbers = [e.transition for e in c.drive.events if e.axis == 0]
    assert numbers == [1, 2, 7, 2, 7, 2, 3, 6, 3, 10, 2, 3, 10, 2, 3, 4, 5, 4, 8, 3, 4, 9]


def test_axes_have_independent_state_machines() -> None:
    c = Cell()
    c.step((0x06, 0x00))
    assert c.states() == (State.READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED)


def test_quick_stop_command_brakes_then_switch_on_disabled() -> None:
    c = Cell()
    c.enable()
    c.step(target=(20.0, -20.0), n=300)
    v0 = c.out.axes[0].velocity
    assert v0 > 20.0
    c.step(0x0B)  # quick stop: bit 2 cleared
    assert _state_of(c.out) is State.QUICK_STOP_ACTIVE
    assert c.out.axes[0].statusword & SW.QUICK_STOP == 0
    n = 1
    while _state_of(c.out) is State.QUICK_STOP_ACTIVE:
        prev = c.out.axes[0].velocity
        c.step(0x0B)
        assert prev - c.out.axes[0].velocity <= 300.0 * DT + 1e-9  # decel_quick_stop
        n += 1
        assert n < 1000
    assert _state_of(c.out) is State.SWITCH_ON_DISABLED and c.out.axes[0].velocity == 0.0
    assert n == pytest.approx(v0 / (300.0 * DT), abs=2)


def test_quick_stop_option_6_holds_and_transition_16_resumes() -> None:
    c = Cell(Drive(DriveConfig(quick_stop_option=6)))
    c.enable()
    c.step(target=(2.0, 0.0), n=100)
    c.step(0x0B, n=300)
    assert _state_of(c.out) is State.QUICK_STOP_ACTIVE and c.out.axes[0].velocity == 0.0
    p = c.out.axes[0].position
    c.step(0x0B, n=50)
    assert c.out.axes[0].position == pytest.approx(p, abs=1e-9)  # held under control
    assert c.out.axes[0].statusword & SW.TARGET_REACHED
    c.step(0x0F, target=(2.0, 0.0))
    assert _state_of(c.out) is State.OPERATION_ENABLED
    assert [e.transition for e in c.drive.events if e.axis == 0][-2:] == [11, 16]


def test_homing_on_current_position() -> None:
    cfg = DriveConfig(home_offset_rad=(1.25, -0.5))
    c = Cell(Drive(cfg))
    c.enable()
    assert c.positions() == (0.0, 0.0)  # incremental encoder: 0 at power-up
    c.step(0x0F, mode=HOMING)
    assert c.out.axes[0].mode_display == HOMING
    assert not c.out.axes[0].statusword & SW.OMS_12  # not homed yet
    c.step(0x1F, mode=HOMING)  # bit 4 rising: start homing
    sw = c.out.axes[0].statusword
    assert sw & SW.OMS_12 and sw & SW.TARGET_REACHED and not sw & SW.OMS_13
    assert c.positions() == pytest.approx((1.25, -0.5))
    # physical angle unchanged; bus frame now agrees with the home offset
    assert c.out.arm_rad == pytest.approx(cfg.initial_arm_rad)
    c.step(0x0F, mode=PP, target=(1.75, -0.5), n=500)
    assert c.positions() == pytest.approx((1.75, -0.5), abs=1e-4)
    assert c.out.arm_rad[0] == pytest.approx(cfg.initial_arm_rad[0] + 0.5, abs=1e-4)


def test_default_home_offset_makes_bus_and_arm_agree() -> None:
    c = Cell()
    c.enable()
    c.home()
    assert c.positions() == pytest.approx(c.out.arm_rad)


def test_following_error_fault_and_fault_reset() -> None:
    c = Cell()
    c.enable()
    target = (1.0, 0.0)
    c.step(target=target, blocked=(True, False))
    n = 1
    while _state_of(c.out) is State.OPERATION_ENABLED:
        c.step(target=target, blocked=(True, False))
        n += 1
        assert n < 500
    assert _state_of(c.out) in (State.FAULT_REACTION_ACTIVE, State.FAULT)
    c.step(target=target, blocked=(True, False), n=5)
    a0 = c.out.axes[0]
    assert _state_of(c.out) is State.FAULT and a0.statusword & SW.FAULT
    assert a0.error_code == ErrorCode.FOLLOWING_ERROR == 0x8611
    assert _state_of(c.out, 1) is State.OPERATION_ENABLED  # the other axis is not affected
    assert c.drive.counters.following_error_faults == 1
    # bit 7 going 0 -> 1 is a fault reset (transition 15)
    c.step((0x8F, 0x0F))
    assert _state_of(c.out) is State.SWITCH_ON_DISABLED
    # back to FAULT once more, then hold bit 7 high through the fault: no reset without an edge
    c.enable()
    c.step((0x8F, 0x0F), target=target, blocked=(True, False), n=100)
    assert _state_of(c.out) is State.FAULT
    c.step((0x8F, 0x0F), n=3)
    assert _state_of(c.out) is State.FAULT
    c.step((0x0F, 0x0F))
    c.step((0x8F, 0x0F))
    assert _state_of(c.out) is State.SWITCH_ON_DISABLED
    assert c.out.axes[0].error_code == 0
    assert [e.transition for e in c.drive.events if e.axis == 0][-2:] == [14, 15]


@pytest.mark.parametrize("timeout", [1, 3, 10])
def test_lost_commands_quick_stop_after_n_cycles(timeout: int) -> None:
    c = Cell(Drive(DriveConfig(command_timeout_cycles=timeout)))
    c.enable()
    c.step(target=(10.0, -10.0), n=300)
    v0 = c.out.axes[0].velocity
    for _ in range(timeout - 1):  # still moving on the last command
        c.step(valid=False)
        assert _state_of(c.out) is State.OPERATION_ENABLED
        assert c.out.axes[0].velocity >= v0 - 1e-9
    c.step(valid=False)
    assert _state_of(c.out) is State.QUICK_STOP_ACTIVE
    assert c.drive.events[-1].cause == "command timeout" and c.drive.events[-1].transition == 11
    speeds = [c.out.axes[0].velocity]
    while _state_of(c.out) is State.QUICK_STOP_ACTIVE:
        c.step(valid=False)
        speeds.append(c.out.axes[0].velocity)
        assert len(speeds) < 1000
    assert speeds[-1] == 0.0 and _state_of(c.out) is State.SWITCH_ON_DISABLED
    decel = [(a - b) / DT for a, b in zip(speeds, speeds[1:])]
    assert max(decel) <= 300.0 + 1e-6  # the quick stop deceleration, never more
    assert c.drive.counters.command_timeouts == 1
    # commands come back: the MN must run the enable sequence again
    c.step(0x0F)
    assert _state_of(c.out) is State.SWITCH_ON_DISABLED
    c.enable()


def test_single_missed_cycles_do_not_stop() -> None:
    c = Cell()
    c.enable()
    for _ in range(50):
        c.step(target=(1.0, 1.0), n=2)
        c.step(valid=False, n=2)
    assert _state_of(c.out) is State.OPERATION_ENABLED
    assert c.drive.counters.invalid_cycles == 100 and c.drive.counters.command_timeouts == 0


def test_sto_removes_torque_in_the_same_cycle() -> None:
    c = Cell()
    c.enable()
    c.step(target=(10.0, 10.0), n=300)
    v0 = c.out.axes[0].velocity
    out = c.step(sto=True, target=(10.0, 10.0))
    assert out.sto_active and out.axes[0].statusword & SW.MS_14
    assert _state_of(out) is State.SWITCH_ON_DISABLED
    # no torque: the arm only coasts on friction, it is no longer driven toward the target
    assert out.axes[0].velocity == pytest.approx(v0 - 20.0 * DT)
    assert c.drive.events[-1].cause == "STO"
    # while STO stays, no command brings torque back
    for cw in (0x06, 0x07, 0x0F):
        c.step(cw, sto=True)
        assert c.states() == (State.SWITCH_ON_DISABLED,) * 2
    c.step(0x0F, sto=True, n=3000)
    assert c.out.axes[0].velocity == 0.0
    # STO released: the normal enable sequence works again
    c.step(0x00)
    c.enable()
    assert c.drive.counters.sto_activations == 1


def test_sto_during_fault_reaction_ends_in_fault() -> None:
    c = Cell()
    c.enable()
    c.step(target=(1.0, 0.0), blocked=(True, False), n=300)
    assert _state_of(c.out) is State.FAULT
    c = Cell()
    c.enable()
    c.step(target=(5.0, 0.0), n=200)
    # force a fault reaction by blocking mid-move, then STO on the very next cycle
    while _state_of(c.out) is not State.FAULT_REACTION_ACTIVE:
        c.step(target=(5.0, 0.0), blocked=(True, False))
    c.step(sto=True, blocked=(True, False))
    assert _state_of(c.out) is State.FAULT


def test_software_limit_sets_internal_limit_bit() -> None:
    from appliances.cn_drive.axis import AxisParams

    ax = AxisParams(position_min=-1.0, position_max=1.0)
    c = Cell(Drive(DriveConfig(axes=(ax, ax), initial_arm_rad=(0.0, 0.0))))
    c.enable()
    c.step(target=(3.0, 0.5), n=400)
    assert c.out.axes[0].statusword & SW.INTERNAL_LIMIT_ACTIVE
    assert not c.out.axes[1].statusword & SW.INTERNAL_LIMIT_ACTIVE
    assert c.positions()[0] == pytest.approx(1.0, abs=1e-4)


def test_bad_mode_is_counted_and_ignored() -> None:
    c = Cell()
    c.step(0x06, mode=99)
    assert c.out.axes[0].mode_display == PP and c.drive.counters.bad_mode == 2


def test_bad_config_and_dt_refused() -> None:
    with pytest.raises(ValueError, match="quick_stop_option"):
        DriveConfig(quick_stop_option=3)
    with pytest.raises(ValueError, match="command_timeout_cycles"):
        DriveConfig(command_timeout_cycles=0)
    with pytest.raises(ValueError, match="needs 2 entries"):
        DriveConfig(initial_arm_rad=(0.0,))
    with pytest.raises(ValueError, match="dt_s"):
        Drive().step(0.0, DriveInputs(True, (AxisCommand(), AxisCommand())))


def test_bus_units() -> None:
    assert to_units(1.0) == 1_000_000 and from_units(-2_500_000) == -2.5
    assert to_units(1e9) == 0x7FFF_FFFF and to_units(-1e9) == -0x8000_0000
    assert from_units(to_units(math.pi)) == pytest.approx(math.pi, abs=1e-6)


CSP = int(ModeOfOperation.CYCLIC_SYNC_POSITION)


def test_cyclic_synchronous_position_takes_each_target_as_the_set_position() -> None:
    """CSP (0x6060 = 8): the set position lands on every cycle's target, with its speed fed
    forward, so the arm follows a moving target with no lag beyond the loop's; a missing PReq
    carries the set position on at its speed."""
    c = Cell()
    c.enable()
    c.home()
    start = c.positions()
    speed, accel = 2.0, 100.0  # rad/s (a ball at ~0.3 m/s), rad/s²: as the panel shapes them
    pos, v = 0.0, 0.0
    for n in range(1, 301):
        v = min(speed, v + accel * DT)
        pos += v * DT
        t = (start[0] + pos, start[1] - pos)
        out = c.step(0x0F, mode=CSP, target=t)
        assert c.drive.axes[0].axis.p_set == t[0]  # exactly the target, at each cycle's end
    assert out.axes[0].mode_display == CSP
    assert out.axes[0].statusword & SW.OMS_12  # following the target
    assert not out.axes[0].statusword & SW.INTERNAL_LIMIT_ACTIVE
    # after the ramp-in the actual position is within 0.1 mrad of the set position
    assert abs(out.axes[0].following_error) < 1e-4 and abs(out.axes[1].following_error) < 1e-4
    assert c.drive.axes[0].axis.v_set == pytest.approx(speed)
    # missing PReqs (a host stall): the set position carries on at its speed, and the next
    # set position continues the ramp without a following error
    p_set = c.drive.axes[0].axis.p_set
    for k in range(1, c.drive.config.command_timeout_cycles):  # short of the quick stop
        c.step(0x0F, mode=CSP, target=(0.0, 0.0), valid=False)
        pos += speed * DT
        assert c.drive.axes[0].axis.p_set == pytest.approx(p_set + speed * k * DT)
    for n in range(100):
        pos += speed * DT
        out = c.step(0x0F, mode=CSP, target=(start[0] + pos, start[1] - pos))
    assert abs(out.axes[0].following_error) < 1e-4
    assert c.drive.counters.following_error_faults == 0


def test_a_cyclic_target_the_motor_cannot_follow_is_approached_within_its_limits() -> None:
    """After a stall the next set position may lie far ahead: taken in one cycle it would trip
    the following error; the drive approaches it at its profile acceleration instead (bit 11
    while it does) and then lands on the targets again."""
    c = Cell()
    c.enable()
    c.home()
    p0, p1 = c.positions()
    ax = c.drive.axes[0].axis
    prev = ax.v_set
    for n in range(400):
        out = c.step(0x0F, mode=CSP, target=(p0 + 0.2, p1))  # 0.2 rad at once
        assert abs(ax.v_set - prev) <= ax.p.a_motor * DT + 1e-9
        assert ax.p_set <= p0 + 0.2  # no overshoot
        prev = ax.v_set
        if n == 0:
            assert out.axes[0].statusword & SW.INTERNAL_LIMIT_ACTIVE
    assert ax.p_set == p0 + 0.2 and abs(out.axes[0].following_error) < 1e-4
    assert c.drive.counters.following_error_faults == 0
