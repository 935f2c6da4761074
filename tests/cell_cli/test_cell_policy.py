"""The cycle `eplcell up` picks when --cycle-us is not given (docs/BENCHMARKS.md, whole cell)."""
from __future__ import annotations

import pytest

from eplcell.commands.up import START_ORDER, default_cycle_us, parse_appliances


@pytest.mark.parametrize("cores, expected", [(1, 2000), (2, 2000), (3, 2000), (4, 1000), (16, 1000)])
def test_the_whole_cell_gets_2_ms_below_four_cores(cores: int, expected: int) -> None:
    assert default_cycle_us(tuple(START_ORDER), cores) == expected


@pytest.mark.parametrize("spec", ["powerlink", "mn_panel,cn_io", "plant,cn_camera,mn_panel"])
def test_without_the_whole_cell_it_is_1_ms_on_two_cores(spec: str) -> None:
    assert default_cycle_us(parse_appliances(spec), 2) == 1000
