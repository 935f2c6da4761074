"""What `eplcell up` picks by itself: the cycle without --cycle-us, each appliance's nice value
and autogroup, the MN's PRes timeout without real time
(docs/BENCHMARKS.md, whole cell and without root)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from appliances.common.node_cli import MnOptions, cell_pres_timeout_us, mn_options
from epl.profiles import node_profile
from eplcell.cell import NICENESS, niceness
from eplcell.run_folder import RunFolder, set_autogroup_nice
from eplcell.commands.up import START_ORDER, default_cycle_us, parse_appliances
from eplcell.topology import CellOptions, argv, settings
from tests.helpers import ROOT


@pytest.mark.parametrize("cores, expected", [(1, 2000), (2, 2000), (3, 2000), (4, 1000), (16, 1000)])
def test_without_real_time_the_whole_cell_gets_2_ms_below_four_cores(cores: int,
                                                                     expected: int) -> None:
    assert default_cycle_us(tuple(START_ORDER), cores, rt=False) == expected


@pytest.mark.parametrize("cores, expected", [(1, 2000), (2, 1000), (4, 1000)])
def test_with_real_time_the_whole_cell_gets_1_ms_from_two_cores(cores: int,
                                                                expected: int) -> None:
    assert default_cycle_us(tuple(START_ORDER), cores, rt=True) == expected


@pytest.mark.parametrize("spec", ["powerlink", "mn_panel,cn_io", "plant,cn_camera,mn_panel"])
def test_without_the_whole_cell_it_is_1_ms_on_two_cores(spec: str) -> None:
    assert default_cycle_us(parse_appliances(spec), 2, rt=False) == 1000


def test_without_root_the_nice_values_keep_their_differences_from_zero_up() -> None:
    assert niceness("cn_camera", True) == -10 and niceness("vision_pc", True) == 0
    unprivileged = {n: niceness(n, False) for n in NICENESS}
    assert min(unprivileged.values()) == 0  # nobody may go below 0 without CAP_SYS_NICE
    assert unprivileged["vision_pc"] - unprivileged["mn_panel"] == 10  # the nodes still ahead
    assert unprivileged["plant"] == unprivileged["cn_io"] == 0


@click.command()
@mn_options
def _panel_timeout(**kwargs) -> None:
    """The panel's way with its options: 0x1F92 of CN 1 as its dictionary ends up, in µs."""
    opts = MnOptions.take(kwargs).with_cell_pres_timeout()
    od = node_profile("mn").object_dictionary()
    opts.configure(od)
    click.echo(int(od.get(0x1F92, 1)) // 1000)


def _timeout(*args: str) -> int:
    r = CliRunner().invoke(_panel_timeout, ["--transport", "udp", *args])
    assert r.exit_code == 0, r.output
    return int(r.output)


PROFILE_US = 400  # epl/profiles.py: NMT_MNCNPResTimeout_AU32 of the cell's MN


@pytest.mark.parametrize("cycle_us, expected", [(2000, 900), (2500, 1125), (4000, 1200),
                                                 (20000, 1200)])
def test_without_real_time_the_pres_timeout_widens_with_the_cycle(cycle_us: int,
                                                                  expected: int) -> None:
    assert cell_pres_timeout_us(cycle_us, rt=False) == expected
    assert _timeout("--cycle-us", str(cycle_us)) == expected


@pytest.mark.parametrize("cycle_us", [500, 1000, 1999])
def test_below_2_ms_the_pres_timeout_stays_the_profiles(cycle_us: int) -> None:
    assert cell_pres_timeout_us(cycle_us, rt=False) is None
    assert _timeout("--cycle-us", str(cycle_us)) == PROFILE_US


def test_with_real_time_or_a_given_timeout_the_pres_timeout_is_the_configured_one() -> None:
    assert cell_pres_timeout_us(2000, rt=True) is None
    assert _timeout("--cycle-us", "2000", "--rt") == PROFILE_US
    assert _timeout("--cycle-us", "2000", "--pres-timeout-us", "700") == 700


@pytest.mark.timeout(60)
def test_a_cdc_keeps_its_own_pres_timeout(tmp_path) -> None:
    cdc = tmp_path / "cell.cdc"  # a CDC carries its own 0x1F92: the user's, kept
    subprocess.run([sys.executable, "-m", "eplcell", "cdc", "-o", str(cdc), "--cycle-us", "2000",
                    "--pres-timeout-us", "650"], check=True, capture_output=True, timeout=50,
                   cwd=ROOT)
    assert _timeout("--cycle-us", "2000", "--cdc", str(cdc)) == 650


def test_eplcell_up_leaves_the_pres_timeout_to_the_panel() -> None:
    """The panel decides (compose starts the same panel): `eplcell up` passes none."""
    opts = CellOptions(cycle_us=2000, rt=False)
    s = settings(("mn_panel",), "udp", None, opts)["mn_panel"]
    assert "--pres-timeout-us" not in argv(s, opts, Path("/tmp/run"))


def _autogroups_on() -> bool:
    try:
        return Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        return False


@pytest.mark.timeout(20)
def test_an_appliance_session_gets_its_nice_value_as_its_autogroup_nice() -> None:
    if not _autogroups_on():
        pytest.skip("this kernel has no scheduler autogroups (sched(7))")
    p = subprocess.Popen(["sleep", "10"], start_new_session=True)
    try:
        before = Path(f"/proc/{p.pid}/autogroup").read_text()
        assert before.split()[-1] == "0", before
        assert set_autogroup_nice(p.pid, 7)
        after = Path(f"/proc/{p.pid}/autogroup").read_text()
        assert after.split()[-2:] == ["nice", "7"], after
    finally:
        p.kill()
        p.wait()
    assert not set_autogroup_nice(p.pid, 7)  # gone: a failure to report, not to raise


@pytest.mark.timeout(20)
def test_an_appliance_started_again_from_the_run_folder_keeps_its_autogroup_nice(
        tmp_path) -> None:
    """`eplcell fault kill` ends by starting the appliance again from NAME.argv.json."""
    if not _autogroups_on():
        pytest.skip("this kernel has no scheduler autogroups (sched(7))")
    folder = RunFolder(tmp_path)
    folder.started("vision_pc", ["nice", "-n", "7", "sleep", "10"], None, 0, nice=7)
    p = folder.respawn("vision_pc")
    try:
        ag = Path(f"/proc/{p.pid}/autogroup").read_text()
        assert ag.split()[-2:] == ["nice", "7"], ag
    finally:
        p.kill()
        p.wait()
