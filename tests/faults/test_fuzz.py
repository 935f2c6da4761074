"""Bounded fuzz runs of every harness (fuzz/harnesses.py) under atheris, and the inputs the
fuzzers found, replayed as regression tests.

EPLCELL_FUZZ_SECONDS (default 10) sets the time per harness; a crash fails the test and shows
the input. Without atheris the harnesses run on hypothesis-generated input instead.
"""
from __future__ import annotations

import base64
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import epl
from fuzz.harnesses import HARNESSES, decode
from tests.helpers import pip_hint

ROOT = Path(__file__).resolve().parents[2]
SECONDS = int(os.environ.get("EPLCELL_FUZZ_SECONDS", "10"))

try:
    import atheris  # noqa: F401
    HAVE_ATHERIS = True
except ImportError:
    HAVE_ATHERIS = False


def seeds() -> list[bytes]:
    """Valid frames of every type, so the fuzzers start inside the codec's accepted space."""
    fs = [epl.SoC(src=240, net_time=123, relative_time=7), epl.PReq(dst=2, src=240, rd=True,
          payload=bytes(36)), epl.PRes(src=2, nmt_status=0xFD, payload=bytes(36)),
          epl.SoA(src=240, nmt_status=0xFD, requested_service_id=1,
                  requested_service_target=2),
          epl.IdentResponse(src=2, host_name="cn-drive"),
          epl.StatusResponse(src=2, nmt_status=0xFD),
          epl.NMTCommand(dst=2, src=240, command_id=0x28),
          epl.Sdo(dst=2, src=240, receive_con=1, send_con=1)]
    enc = [epl.encode(f) for f in fs]
    return [bytes([0]) + e for e in enc] + [bytes([4, 0]) + b"".join(
        bytes([len(e)]) + e for e in enc[:4])] + [bytes([0]) + bytes([len(e) - 4]) + e[4:]
                                                   for e in enc[-1:]]


@pytest.mark.skipif(not HAVE_ATHERIS, reason=f"atheris is not installed: {pip_hint('fuzz')}")
@pytest.mark.timeout(SECONDS + 60)
@pytest.mark.parametrize("name", sorted(HARNESSES))
def test_fuzz_harness_bounded_run(name: str, tmp_path: Path) -> None:
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    for i, s in enumerate(seeds()):
        (corpus / f"seed{i}").write_bytes(s)
    r = subprocess.run([sys.executable, "-m", "fuzz.run", name, f"-max_total_time={SECONDS}",
                        f"-artifact_prefix={tmp_path}/", "-print_final_stats=1", str(corpus)],
                       cwd=ROOT, capture_output=True, text=True, timeout=SECONDS + 50)
    crashes = sorted(tmp_path.glob("crash-*")) + sorted(tmp_path.glob("timeout-*"))
    detail = "\n".join(f"{c.name}: {base64.b64encode(c.read_bytes()).decode()}" for c in crashes)
    assert r.returncode == 0 and not crashes, f"{name} crashed:\n{detail}\n{r.stderr[-3000:]}"
    runs = re.search(r"Done (\d+) runs in (\d+) second", r.stderr)
    assert runs and int(runs.group(1)) > 100, r.stderr[-2000:]


@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.binary(max_size=300), name=st.sampled_from(sorted(HARNESSES)))
def test_harnesses_on_hypothesis_input(data: bytes, name: str) -> None:
    """The fallback fuzzer (and a quick check that the harnesses run without atheris)."""
    HARNESSES[name](data)


# -- what the fuzzers found ------------------------------------------------------------------------
def test_found_sdo_reserved_octet_round_trip_is_exact() -> None:
    """atheris (decode, 10 s) found an SDO whose command layer has only its reserved octet
    set: it decoded to a NIL command but encoded back as no command at all. The codec now
    ignores reserved octets when it decides whether a command layer is present."""
    data = base64.b64decode("CIYBhgUBQQAA6gAAAAAAA34A")
    decode(data)  # the harness must not raise
    f = epl.decode(data[1:])
    assert isinstance(f, epl.Sdo) and f.command is None
    assert epl.decode(epl.encode(f)) == f
