"""What `eplcell up` picks by itself: the cycle without --cycle-us, each appliance's nice value
(docs/BENCHMARKS.md, whole cell and without root)."""
from __future__ import annotations

import pytest

from eplcell.cell import NICENESS, niceness
from eplcell.commands.up import START_ORDER, default_cycle_us, parse_appliances


@pytest.mark.parametrize("cores, expected", [(1, 2000), (2, 2000), (3, 2000), (4, 1000), (16, 1000)])
def test_the_whole_cell_gets_2_ms_below_four_cores(cores: int, expected: int) -> None:
    assert default_cycle_us(tuple(START_ORDER), cores) == expected


@pytest.mark.parametrize("spec", ["powerlink", "mn_panel,cn_io", "plant,cn_camera,mn_panel"])
def test_without_the_whole_cell_it_is_1_ms_on_two_cores(spec: str) -> None:
    assert default_cycle_us(parse_appliances(spec), 2) == 1000


def test_without_root_the_nice_values_keep_their_differences_from_zero_up() -> None:
    assert niceness("cn_camera", True) == -10 and niceness("vision_pc", True) == 0
    unprivileged = {n: niceness(n, False) for n in NICENESS}
    assert min(unprivileged.values()) == 0  # nobody may go below 0 without CAP_SYS_NICE
    assert unprivileged["vision_pc"] - unprivileged["mn_panel"] == 10  # the nodes still ahead
    assert unprivileged["plant"] == unprivileged["cn_io"] == 0
