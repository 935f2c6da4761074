"""A synthetic capture with known timing, and the figures it must give, computed from the
synthesis parameters directly (not through the analysis code)."""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
import pytest

from epl import frames as F
from epltools.analysis import synth
from epl.constants import NMTState

CYCLES = 3000
SKIPS = (700, 1900, 1901)  # one single and one double skip: 3 skipped cycles in 2 gaps
STATES = ((0, NMTState.PRE_OPERATIONAL_2), (400, NMTState.READY_TO_OPERATE),
          (900, NMTState.OPERATIONAL))
#: frames the codec rejects, and the DecodeError field each must be counted under
BAD = (
    (bytes([0x04, 0xFF, 0x02, 0xFD, 0, 0, 0, 0, 0xFF, 0x0F]) + bytes(36), "PRes.Size"),
    (bytes([0x06, 0xF0, 0x01, 0x42]) + bytes(42), "ASnd.ServiceID"),
    (bytes([0x0D, 0xFF, 0xF0]) + bytes(43), "MessageType"),
    (bytes([0x05, 0xFF, 0xF0, 0xFD, 0, 0, 0x77, 0, 0x20]) + bytes(37), "SoA.RequestedServiceID"),
)
UNSOLICITED_NODE = 2


def scenario(cycles: int = CYCLES) -> synth.CellTiming:
    tm = synth.cell_timing(cycles, seed=7, jitter_ns=25_000, skip_slots=SKIPS, missing=0.02,
                           states=STATES, status_every=37)
    for j, (data, _) in enumerate(BAD):
        k = 100 + 300 * j
        tm.extra.append((int(tm.soa_ns[k]) + 200_000, 1, data))
    # a PRes nobody asked for, in the asynchronous phase (state as the CN's current one)
    k = cycles - 500
    i = tm.nodes.index(UNSOLICITED_NODE)
    tm.extra.append((int(tm.soa_ns[k]) + 300_000, UNSOLICITED_NODE,
                     F.encode(F.PRes(UNSOLICITED_NODE, nmt_status=int(tm.cn_state[i, k])))))
    # an ARP frame: not POWERLINK, counted apart
    arp = b"\xff" * 6 + bytes(6) + struct.pack(">H", 0x0806) + bytes(46)
    tm.foreign.append((int(tm.soa_ns[50]) + 100_000, arp))
    return tm


@dataclass(frozen=True)
class Expected:
    cycle_us: float
    periods_us: np.ndarray
    jitter_us: np.ndarray
    start_dev_us: np.ndarray
    skipped: int
    gaps: int
    iso_us: np.ndarray
    async_us: np.ndarray
    soa_to_asnd_us: np.ndarray
    latency_us: dict[int, np.ndarray]
    missed: dict[int, int]
    unsolicited: dict[int, int]
    transitions: dict[int, list[tuple[int, str]]]
    undecodable: dict[str, int]
    pres_frames: int


def expected(tm: synth.CellTiming, cycle_us: float | None = None) -> Expected:
    soc, soa = tm.soc_ns, tm.soa_ns
    P = np.diff(soc).astype(float)
    c = cycle_us * 1000 if cycle_us else float(np.median(P))
    n = np.diff(tm.slots).astype(float)  # the grid slots each period really spans
    slots = tm.slots.astype(float)
    A = np.stack([np.ones_like(slots), slots], 1)
    y = (soc - soc[0]).astype(float)
    coef = np.linalg.lstsq(A, y, rcond=None)[0]
    asnd_t = np.array(sorted(t for t, _ in tm.asnd))
    to_asnd = []
    for k in range(len(soc)):
        end = soc[k + 1] if k + 1 < len(soc) else np.inf
        inside = asnd_t[(asnd_t > soa[k]) & (asnd_t < end)]
        if inside.size:
            to_asnd.append((inside[0] - soa[k]) / 1000)
    lat, missed, unsol, trans = {}, {}, {}, {}
    for i, node in enumerate(tm.nodes):
        l_ns = tm.pres_latency_ns[i]
        lat[node] = l_ns[l_ns != synth.MISSING] / 1000
        missed[node] = int(np.count_nonzero(l_ns == synth.MISSING))
        unsol[node] = 0
        obs = [(int(tm.preq_ns[i, k] + l_ns[k]), int(tm.cn_state[i, k]))
               for k in range(len(soc)) if l_ns[k] != synth.MISSING]
        obs += [(t, fr.nmt_status) for t, fr in tm.asnd
                if isinstance(fr, F.StatusResponse) and fr.src == node]
        trans[node] = _changes(obs)
    unsol[UNSOLICITED_NODE] = 1
    trans[240] = _changes([(int(t), int(s)) for t, s in zip(soa, tm.mn_state)])
    undecodable: dict[str, int] = {}
    for _, field in BAD:
        undecodable[field] = undecodable.get(field, 0) + 1
    pres = sum(len(v) for v in lat.values()) + 1 + sum(f == "PRes.Size" for _, f in BAD)
    return Expected(c / 1000, P / 1000, np.abs(P - n * c) / 1000,
                    np.abs(y - A @ coef) / 1000, int((n - 1).sum()),
                    int(np.count_nonzero(n > 1)), (soa - soc) / 1000,
                    (soc[1:] - soa[:-1]) / 1000, np.array(to_asnd), lat, missed, unsol, trans,
                    undecodable, pres)


def _changes(obs: list[tuple[int, int]]) -> list[tuple[int, str]]:
    out: list[tuple[int, str]] = []
    last = None
    for t, s in sorted(obs):
        if s != last:
            out.append((t, NMTState(s).name))
            last = s
    return out


def summary(values: np.ndarray) -> dict:
    p50, p99 = np.percentile(values, [50, 99])
    return {"p50": p50, "p99": p99, "max": values.max(), "mean": values.mean(),
            "n": values.size}


@pytest.fixture(scope="session")
def timing() -> synth.CellTiming:
    return scenario()


@pytest.fixture(scope="session")
def cell_pcap(tmp_path_factory, timing) -> str:
    path = tmp_path_factory.mktemp("latency") / "cell.pcap"
    synth.write_capture(path, timing)
    return str(path)
