"""Cycle timing from the frame table, all vectorised over the capture.

Definitions (times are capture timestamps; P_k = SoC_{k+1} − SoC_k, c = the cycle time):

* cycle time c: ``--cycle-us`` if given, else the median SoC period.
* skipped cycles: a period P > 1.5·c spans n = round(P/c) grid slots, so n − 1 cycles were
  skipped (the MN's MNCycTimeExceed, 0x1C02, counts them). For P ≤ 1.5·c, n = 1.
* SoC jitter (``jitter_us``, what openPOWERLINK users call SoC jitter): |P − n·c| per period,
  i.e. |P − c| for every normal period; a skip is counted once as a skip, not as a cycle of
  jitter.
* SoC start deviation: each SoC's distance from the ideal grid a + b·s_k, where s_k is its grid
  slot (skips included) and a, b the least-squares fit. Fitting b (reported as
  ``grid_period_us``) keeps drift between the MN's clock and the capturing clock out of it.
* isochronous phase: SoC → the first SoA of that cycle; asynchronous phase: that SoA → the next
  SoC; SoA → ASnd: that SoA → the first ASnd before the next SoC.
* PReq→PRes response time: PReq to node N → the first PRes from N after it and before the next
  frame the MN sends to open a slot (PReq, SoA or SoC). A PReq with no such PRes is a missed
  PRes (not counted for a PReq that the capture ends after). A PRes from a CN that no PReq
  opened (late, after the next PReq) is counted as unsolicited; the MN's own PRes always is.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from epltools.analysis.stats import Summary
from epltools.analysis.table import ASND, PREQ, PRES, SOA, SOC, FrameTable

_US = 1e-3  # ns -> µs


@dataclass(frozen=True, slots=True)
class CycleFigures:
    cycle_us: float | None
    cycle_source: str  # "--cycle-us" or "median SoC period"
    cycles: int  # SoC frames
    skipped_cycles: int
    skip_gaps: int  # periods > 1.5 cycles
    soc_period: Summary
    jitter: Summary  # |P − n·c|
    start_deviation: Summary  # |SoC − grid|
    grid_period_us: float | None
    isochronous: Summary
    asynchronous: Summary
    soa_to_asnd: Summary
    async_phases_with_asnd: int
    # raw samples for the plot (µs)
    jitter_samples: np.ndarray
    start_dev_samples: np.ndarray


@dataclass(frozen=True, slots=True)
class PollFigures:
    """PReq→PRes per CN."""

    node: int
    polls: int
    missed: int
    unsolicited: int
    latency: Summary
    samples_us: np.ndarray


def cycle_figures(tb: FrameTable, cycle_us: float | None) -> CycleFigures:
    soc = np.flatnonzero(tb.mt == SOC)
    T = tb.t[soc]
    P = np.diff(T).astype(np.float64)
    if cycle_us is not None:
        c, source = float(cycle_us) * 1000.0, "--cycle-us"
    elif len(P):
        c, source = float(np.median(P)), "median SoC period"
    else:
        c, source = None, "no SoC period"
    empty = np.zeros(0)
    if c is None or c <= 0:
        jit = dev = empty
        skipped = gaps = 0
        grid = None
    else:
        n = np.where(P > 1.5 * c, np.rint(P / c), 1.0)
        skipped, gaps = int((n - 1).sum()), int(np.count_nonzero(n > 1))
        jit = np.abs(P - n * c) * _US
        slots = np.concatenate(([0.0], np.cumsum(n)))
        if len(T) >= 2:
            y = (T - T[0]).astype(np.float64)
            A = np.stack([np.ones_like(slots), slots], axis=1)
            (a, b), *_ = np.linalg.lstsq(A, y, rcond=None)
            dev = np.abs(y - (a + b * slots)) * _US
            grid = float(b) * _US
        else:
            dev, grid = empty, None

    # phases: the first SoA after each SoC, before the next SoC
    soa = np.flatnonzero(tb.mt == SOA)
    nxt_soc = np.append(soc[1:], len(tb.t))
    j = np.searchsorted(soa, soc)
    has = j < len(soa)
    has[has] &= soa[j[has]] < nxt_soc[has]
    k = np.flatnonzero(has)
    soa_k = soa[j[k]]
    iso = (tb.t[soa_k] - T[k]) * _US
    closed = k < len(soc) - 1  # an asynchronous phase ends at the next SoC
    asy = (T[k[closed] + 1] - tb.t[soa_k[closed]]) * _US
    asnd = np.flatnonzero(tb.mt == ASND)
    ja = np.searchsorted(asnd, soa_k)
    ha = ja < len(asnd)
    ha[ha] &= asnd[ja[ha]] < nxt_soc[k[ha]]
    to_asnd = (tb.t[asnd[ja[ha]]] - tb.t[soa_k[ha]]) * _US

    return CycleFigures(
        None if c is None else c * _US, source, len(soc), skipped, gaps,
        Summary.of(P * _US), Summary.of(jit), Summary.of(dev), grid, Summary.of(iso),
        Summary.of(asy), Summary.of(to_asnd), int(np.count_nonzero(ha)), jit, dev)


def poll_figures(tb: FrameTable) -> dict[int, PollFigures]:
    mt = tb.mt
    bounds = np.flatnonzero((mt == PREQ) | (mt == SOA) | (mt == SOC))
    pres = np.flatnonzero(mt == PRES)
    preq = np.flatnonzero(mt == PREQ)
    # the slot each PRes falls in: the last MN frame before it
    slot = np.searchsorted(bounds, pres) - 1
    opened = slot >= 0
    b = np.where(opened, bounds[np.maximum(slot, 0)], 0)
    answers = opened & (mt[b] == PREQ) & (tb.dst[b] == tb.src[pres])
    answered_preq, first = np.unique(b[answers], return_index=True)
    answering_pres = pres[answers][first]
    latency_ns = tb.t[answering_pres] - tb.t[answered_preq]

    last_bound = bounds[-1] if len(bounds) else -1
    missed_mask = ~np.isin(preq, answered_preq) & (preq < last_bound)
    unsolicited = pres[~answers]

    nodes = np.union1d(tb.dst[preq], tb.src[pres])
    out: dict[int, PollFigures] = {}
    lat_node = tb.dst[answered_preq]
    for node in nodes.tolist():
        s = latency_ns[lat_node == node] * _US
        out[node] = PollFigures(
            node, int(np.count_nonzero(tb.dst[preq] == node)),
            int(np.count_nonzero(tb.dst[preq[missed_mask]] == node)),
            int(np.count_nonzero(tb.src[unsolicited] == node)), Summary.of(s), s)
    return out
