"""Shared pieces: the panel's dictionary and loop in memory, with the real drive model behind
the drive's mirror objects (no network: the mirror values are what the PRes would carry)."""
from __future__ import annotations

import pytest

from appliances.cn_drive.drive import AxisCommand, Drive, DriveConfig, DriveInputs
from appliances.cn_drive.process_data import from_units, to_units
from appliances.mn_panel.app import PanelConfig, build_od
from appliances.mn_panel.control import PanelLoop
from appliances.mn_panel.kinematics import Kinematics
from appliances.mn_panel.peers import load_peers


class Clock:
    """A settable CLOCK_REALTIME stand-in, advanced one cycle per loop step."""

    def __init__(self, t: int = 1_800_000_000_000_000_000) -> None:
        self.t = t

    def __call__(self) -> int:
        return self.t


class DriveBehindMirror:
    """Closes the loop in memory: the drive mirror's RPDO values -> the real Drive model ->
    its TPDO values, as the drive CN would each cycle."""

    def __init__(self, loop: PanelLoop, dt_s: float = 0.001,
                 config: DriveConfig | None = None) -> None:
        self.loop, self.v, self.k = loop, loop.values, loop.drv
        self.drive = Drive(config)
        self.dt = dt_s
        self.blocked = (False, False)

    def step(self, valid: bool = True) -> None:
        """One drive cycle; ``valid=False``: its PReq did not come (the MN stalled)."""
        v, k = self.v, self.k
        out = self.drive.step(self.dt, DriveInputs(valid, (
            AxisCommand(v[k["cw1"]], v[k["mode1"]], from_units(v[k["target1"]])),
            AxisCommand(v[k["cw2"]], v[k["mode2"]], from_units(v[k["target2"]]))),
            blocked=self.blocked))
        for i, s in enumerate(out.axes, 1):
            v[k[f"sw{i}"]] = s.statusword
            v[k[f"display{i}"]] = s.mode_display
            v[k[f"pos{i}"]] = to_units(s.position)


@pytest.fixture
def clock() -> Clock:
    return Clock()


def make_panel(clock: Clock) -> tuple:
    """(loop, od, peers) with every CN mirrored; the loop reads time from ``clock``."""
    peers = load_peers()
    od = build_od(peers, PanelConfig(), 1000)
    loop = PanelLoop(od, peers, Kinematics(), clock=clock)
    return loop, od, peers


@pytest.fixture
def panel(clock):
    return make_panel(clock)


def run(loop: PanelLoop, drive: DriveBehindMirror, clock: Clock, cycles: int) -> None:
    for _ in range(cycles):
        clock.t += 1_000_000
        loop.step()
        drive.step()
