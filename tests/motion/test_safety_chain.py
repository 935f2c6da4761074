"""The chain as wired in the cabinet: E-stop -> safety relay -> drive STO and valve supply."""
from __future__ import annotations

import json

from click.testing import CliRunner

from appliances.common import cia402
from appliances.common.cia402 import State
from appliances.cn_drive.drive import AxisCommand, Drive, DriveInputs
from appliances.cn_io.io_image import OutputImage, pack_inputs
from appliances.cn_io.safety import SafetyRelay, gate_outputs

DT = 0.001


def test_estop_stops_robot_and_valves_and_restart_needs_reset_and_enable() -> None:
    relay, drive = SafetyRelay(), Drive()
    valves_cmd = OutputImage((True, False) * 4, light=True).word

    def cycle(cw: int, target: float, cab: bool = False, reset: bool = False):
        s = relay.step(DT, pack_inputs(cab, False, reset))
        d = drive.step(DT, DriveInputs(True, (AxisCommand(cw, 1, target),) * 2, sto=s.sto))
        return s, d, gate_outputs(valves_cmd, s.closed)

    cycle(0x00, 0.0)
    s, d, valves = cycle(0x06, 0.0, reset=True)  # manual start of the relay
    assert s.closed and valves == valves_cmd
    for cw in (0x07, 0x0F):
        cycle(cw, 0.0)
    for _ in range(300):
        s, d, _ = cycle(0x0F, 20.0)
    v0 = d.axes[0].velocity
    assert v0 > 20.0
    # E-stop: in this very cycle the drive has no torque and every valve is closed
    s, d, valves = cycle(0x0F, 20.0, cab=True)
    assert d.sto_active and cia402.decode_state(d.axes[0].statusword) is State.SWITCH_ON_DISABLED
    assert d.axes[0].velocity < v0  # coasting, not driven
    assert OutputImage.from_word(valves).valves == (False,) * 8
    # released without reset: still no torque, the MN's enable sequence is refused
    for cw in (0x06, 0x07, 0x0F):
        s, d, valves = cycle(cw, 20.0)
    assert not s.closed and d.sto_active and valves & 0xFF == 0
    assert cia402.decode_state(d.axes[0].statusword) is State.SWITCH_ON_DISABLED
    # reset: the relay closes; the drive still needs the MN's enable sequence
    s, d, valves = cycle(0x0F, 20.0, reset=True)
    assert s.closed and not d.sto_active and valves == valves_cmd
    assert cia402.decode_state(d.axes[0].statusword) is State.SWITCH_ON_DISABLED
    for cw in (0x06, 0x07, 0x0F):
        s, d, _ = cycle(cw, d.axes[0].position)
    assert cia402.decode_state(d.axes[0].statusword) is State.OPERATION_ENABLED


def test_bench_command_runs_and_reports_json() -> None:
    from epltools.bench.drive import command

    res = CliRunner().invoke(command, ["--cycles", "200", "--repeat", "1", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    r = data["results"]["drive.step (2 axes)"]
    assert 0 < r["p50_us"] <= r["p99_us"] <= r["max_us"]
    bad = CliRunner().invoke(command, ["--cycles", "5"])
    assert bad.exit_code == 2 and "--cycles" in bad.output
