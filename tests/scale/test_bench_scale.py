"""`eplcell bench scale`: its argument errors are one line; its search finds the shortest cycle
that holds; a short run with tiny N and a lax cycle gives every figure (no timing asserted)."""
from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from epltools import netns
from epltools.bench import scale
from tests.helpers import child_env


def _bench(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "eplcell", "bench", "scale", *args],
                          capture_output=True, text=True, timeout=timeout, env=child_env(),
                          check=False)


@pytest.mark.parametrize("args, what", [
    (["--cns", "0"], "1..239"),
    (["--cns", "3,240"], "1..239"),
    (["--cns", "three"], "CN counts like"),
    (["--cycle-us", "50"], "--cycle-us"),
    (["--transport", "can"], "--transport"),
    (["--plot", "/no/such/folder/s.png"], "does not exist"),
    (["--plot", "scale.txt"], ".png"),
    (["--measure-s", "0"], "--measure-s"),
    (["--pres-timeout-us", "10"], "--pres-timeout-us"),
])
def test_bad_arguments_are_one_line(args: list[str], what: str) -> None:
    r = _bench(*args, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and what in lines[0] and "Traceback" not in r.stderr, r.stderr


def test_search_finds_the_shortest_cycle_that_holds(monkeypatch, tmp_path: Path) -> None:
    """Upwards by 25 % steps from N × 60 µs, then halving down to the resolution; a probe
    holds only with 0 drops and ≤ 1 % skipped."""
    threshold = 1730
    tried: list[int] = []

    def fake_run(n, cycle_us, **kw):
        tried.append(cycle_us)
        r = scale.Run(n, cycle_us, booted=True, cycles=1000)
        if cycle_us < threshold:  # fails on drops or on skipped cycles, alternately
            if len(tried) % 2:
                r.drops = 1
            else:
                r.skipped_fraction = 0.02
        else:
            r.skipped_fraction = 0.01  # at the limit: holds
        return r

    monkeypatch.setattr(scale, "run_once", fake_run)
    held, probes = scale.shortest_cycle(10, kind="raw", rt=False, probe_s=1, resolution_us=50,
                                        criteria=scale.Criteria(), folder=tmp_path)
    assert threshold <= held <= threshold + 50
    assert tried[0] == 600 and tried == [p.cycle_us for p in probes]
    first = next(i for i, c in enumerate(tried) if c >= threshold)
    up, down = tried[:first + 1], tried[first + 1:]
    assert all(a < b <= scale._round_up(a * 1.25) for a, b in itertools.pairwise(up))
    assert down and all(up[-2] < c < up[-1] for c in down)  # then halving in between
    # never holds: None after the largest cycle
    monkeypatch.setattr(scale, "run_once", lambda n, c, **kw: scale.Run(n, c))
    assert scale.shortest_cycle(3, kind="raw", rt=False, probe_s=1, resolution_us=50,
                                criteria=scale.Criteria(), folder=tmp_path,
                                max_cycle_us=1000)[0] is None


def test_fit_line() -> None:
    f = scale.fit_line([3, 10, 30, 100], [10 + 2.5 * n for n in (3, 10, 30, 100)])
    assert f == {"slope": 2.5, "constant": 10.0, "r2": 1.0}
    assert scale.fit_line([3], [1.0]) is None
    assert scale.fit_line([3, 10], [1.0, None]) is None


def _check_result(out: dict, counts: list[int], cycle_us: int) -> None:
    assert [r["n"] for r in out["results"]] == counts
    for r in out["results"]:
        c = r["cost"]
        assert c["cycle_us"] == cycle_us and c["booted"], c
        # CPU times come in clock ticks (10 ms): a 1 s window of a tiny swarm may show none
        assert c["cycles"] > 0 and c["mn_us_per_cycle"] > 0 and c["pres_p50_us"] > 0
        assert c["mn_us_per_cycle"] >= c["mn_system_us_per_cycle"] >= 0
        assert c["swarm_cpu_percent"] >= 0
        assert c["boot_s"] is not None and c["boot_s"] > 0
        assert r["shortest_cycle_us"] is None and r["probes"] == []  # --no-search
    book = out["bookkeeping_us"]
    assert set(book) == {str(n) for n in counts}
    assert all(b["boot_step_us"] > 0 and b["status_snapshot_us"] > 0 for b in book.values())
    assert out["criteria"] == {"max_drops": 0, "max_skipped_fraction": 0.01}


@pytest.mark.skipif(netns.netns_unavailable_reason() is not None,
                    reason=f"{netns.netns_unavailable_reason()}")
@pytest.mark.timeout(300)
def test_short_run_over_raw_ethernet(tmp_path: Path) -> None:
    png = tmp_path / "scale.png"
    r = _bench("--cns", "1,3", "--cycle-us", "5000", "--measure-s", "1", "--no-search",
               "--json", "--plot", str(png), "--keep", str(tmp_path / "runs"))
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout)
    assert out["transport"] == "raw"
    _check_result(out, [1, 3], 5000)
    g = out["growth"]["mn_us_per_cycle"]
    assert g is not None and set(g) == {"slope", "constant", "r2"}
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "runs" / "n3-cost" / "swarm.log").exists()
    assert not [n for n in netns._netns_names() if n.startswith(f"eplscale-{os.getpid()}")]


@pytest.mark.timeout(300)
def test_short_run_over_udp_prints_its_table() -> None:
    r = _bench("--cns", "2", "--cycle-us", "5000", "--measure-s", "1", "--no-search",
               "--transport", "udp")
    assert r.returncode == 0, r.stderr[-3000:]
    table = r.stdout.splitlines()
    assert table[0].startswith("MN with N CNs, udp") and table[2].split()[:2] == ["2", "5000"]
    assert table[-2].startswith("MN bookkeeping without I/O") and "N=2:" in table[-1]


def test_an_n_that_does_not_boot_at_the_cost_cycle_is_costed_where_it_holds(monkeypatch) -> None:
    """N = 30 did not boot at the default 4.5 ms but held 11.2 ms: its cost comes from there,
    and the growth fit gets its point."""
    from click.testing import CliRunner

    def fake_run(n, cycle_us, **kw):
        if cycle_us < 2000 * n // 10:  # boots from 200 µs per CN up
            return scale.Run(n, cycle_us, note=f"not all {n} CNs OPERATIONAL within 9 s")
        return scale.Run(n, cycle_us, booted=True, boot_s=0.01 * n, cycles=1000,
                         mn_us_per_cycle=100.0 + 20 * n)

    monkeypatch.setattr(scale, "run_once", fake_run)
    monkeypatch.setattr(scale, "bookkeeping_us", lambda n: {})
    r = CliRunner().invoke(scale.command, ["--cns", "3,30", "--json", "--transport", "udp",
                                           "--resolution-us", "500"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    n3, n30 = out["results"]
    assert n3["cost"]["cycle_us"] == 1000 and n3["cost"]["note"] == ""
    assert n30["cost"]["booted"] and n30["cost"]["cycle_us"] == n30["shortest_cycle_us"] > 4500
    assert n30["cost"]["note"].startswith("at 4500 µs: not all 30")
    assert out["growth"]["mn_us_per_cycle"]["slope"] == pytest.approx(20.0)
