"""LDSI, "Less Data Same Information" (Barrios-Avilés et al., IEEE TII 2018, section V).

Four layers over a W×H sensor (128×128 by default): Slayer (the sensor) → Dlayer → Alayer →
Player (the output). Dlayer, Alayer and Player are the inner (W−2)×(H−2) units: sensor pixel
(x, y) with 1 ≤ x ≤ W−2, 1 ≤ y ≤ H−2 is unit (x−1, y−1). Every unit keeps a potential and the
timestamp LT of its last input; one input of weight e at time AT runs `the unit rule`:

1. DT = AT − LT; for every *whole* MTR in DT the potential drops by DERP (Dlayer) or DERC
   (Alayer), never below zero. The fraction of an MTR left over is forgotten (LT moves to AT).
2. The potential rises by e; LT = AT.
3. At or above the threshold (TCE in Dlayer, TNE in Alayer) the unit emits an event at its own
   address and time, and its potential resets to zero.

Connections: Slayer XY → Dlayer XY with weight ERCO. Dlayer XY → Alayer XY with ERCN and → every
other Alayer unit within Chebyshev distance DL of XY with ERNC (DL = 0: XY only). Alayer → Player
one to one: Player events are Alayer events in sensor coordinates, so the output reads like the
input.

Choices this module makes where the paper leaves one (each has a test in tests/cn_camera):

- Border: a Slayer event on the sensor's outer ring (x = 0, x = W−1, y = 0 or y = H−1) has no
  Dlayer unit; it is dropped and counted (`LdsiStats.border`). Alayer neighbours that would lie
  outside the inner region do not exist: DL fan-out is clipped to it, never wrapped.
- ERCN vs ERNC: the Dlayer unit's own Alayer counterpart gets ERCN only, its neighbours ERNC only
  (the paper's figure caption: "…defined by 'ERCN' or 'ERNC', respectively").
- A weight of zero is no connection: the target unit gets no input at all (no decay, LT kept).
  So ERCO = 0 closes the filter and ERNC = 0 makes any DL behave like DL = 0.
- A threshold of zero fires on every input.
- Time: µs (EVENT_DTYPE). MTR is a parameter in µs (the paper speaks of ms; 500 ms = 500_000).
  A late event (AT < LT, e.g. two merged sources) decays nothing and does not move LT back.
- Output order: events leave in input order; the fan-out of one Dlayer event leaves row by row
  (y, then x), all with the time of the Slayer event that caused them. The polarity of an
  output is that of the Slayer event that caused it.
- Polarity is ignored by default. `split_polarity=True` keeps two independent sets of layers,
  one for ON and one for OFF events (an option, not in the paper).
- Parameters may change between batches (`set_params`, written by the MN over SDO): the state
  (potentials, LTs) is kept; the new values apply from the next event on.

- Event times must lie within ±T_LIMIT = 2^58 µs (the packed state below needs it); an event
  outside is malformed: counted in `LdsiStats.bad_time` and dropped.

The per-event work is one precompiled numba kernel over a whole batch; Python runs once per batch
(about a µs: the CN calls it once per 1 ms of events). How it is fast, and stays exact: one flat
int64 state array (a unit is one word, LT << 5 | potential), the unit rule as a table lookup, no
data-dependent branches per unit, an ordered form of the rule for chunks in time order, three
adjacent Alayer units per vector operation, raw pointers (no reference counting); see "The
kernel's state", `_unit` and ldsi_intrinsics.py below, and docs/bench_ldsi.md for the figures.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Mapping

import numba
import numpy as np

from appliances.cn_camera.ldsi_intrinsics import (
    alayer_row,
    load8,
    load16,
    load64,
    lowest_bit,
    lowest_bit_or_width,
    mulhi,
    record_bytes,
    store64,
    umin,
    words,
)
from appliances.common.events import EVENT_DTYPE

# --------------------------------------------------------------------------------------------
# Parameters with limits (the CN stage turns these into object-dictionary entries)


@dataclass(frozen=True)
class ParamLimit:
    """Allowed range of one parameter, as an OD entry needs it (inclusive bounds)."""

    name: str
    min: int
    max: int
    unit: str
    doc: str


def param(default: int, lo: int, hi: int, doc: str, unit: str = "") -> Any:
    """A dataclass field that carries its own limits in metadata."""
    return field(default=default, metadata={"min": lo, "max": hi, "unit": unit, "doc": doc})


def param_limits(cls: type) -> dict[str, ParamLimit]:
    """name -> ParamLimit for every field of a parameter dataclass declared with `param`."""
    return {
        f.name: ParamLimit(f.name, f.metadata["min"], f.metadata["max"], f.metadata["unit"],
                           f.metadata["doc"])
        for f in dataclasses.fields(cls)
    }


def check_limits(obj: Any) -> None:
    """Raise ValueError naming the first field that is not an int inside its limits."""
    for name, lim in param_limits(type(obj)).items():
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"{name} must be an integer, got {value!r}")
        if not lim.min <= value <= lim.max:
            raise ValueError(f"{name}={value} outside [{lim.min}, {lim.max}] {lim.unit}".rstrip())


@dataclass(frozen=True)
class LdsiParams:
    """The paper's LDSI parameters. Small ints 0..10 as the paper found useful; MTR in µs.

    The defaults are the "medium" preset (appliances/cn_camera/presets.py).
    """

    ERCO: int = param(1, 0, 10, "Dlayer potential rise per Slayer event at the same address")
    ERCN: int = param(2, 0, 10, "Alayer potential rise per Dlayer event at the same address")
    ERNC: int = param(1, 0, 10, "Alayer potential rise per Dlayer event at a neighbour (≤ DL)")
    TCE: int = param(2, 0, 10, "Dlayer threshold: fire at or above it")
    TNE: int = param(8, 0, 10, "Alayer threshold: fire at or above it")
    MTR: int = param(10_000, 1, 60_000_000, "time after which a potential decays", "us")
    DERP: int = param(1, 0, 10, "Dlayer potential drop per whole MTR without input")
    DERC: int = param(1, 0, 10, "Alayer potential drop per whole MTR without input")
    DL: int = param(1, 0, 10, "Alayer neighbourhood (Chebyshev radius) fed by one Dlayer unit")

    def __post_init__(self) -> None:
        check_limits(self)

    def replace(self, **changes: int) -> "LdsiParams":
        unknown = set(changes) - set(LDSI_LIMITS)
        if unknown:
            raise ValueError(f"unknown LDSI parameter(s): {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **changes)

    def as_array(self) -> np.ndarray:
        """The kernel's view: int64 in the order of `_P_*` below."""
        return np.array([getattr(self, n) for n in _PARAM_ORDER], dtype=np.int64)


_PARAM_ORDER = ("ERCO", "ERCN", "ERNC", "TCE", "TNE", "MTR", "DERP", "DERC", "DL")
LDSI_LIMITS: Mapping[str, ParamLimit] = param_limits(LdsiParams)


@dataclass(frozen=True)
class LdsiStats:
    """Counters since construction or the last reset()."""

    events_in: int = 0
    outside: int = 0  # x/y outside the sensor: malformed, dropped
    border: int = 0  # on the outer ring, no Dlayer unit: dropped by design
    dlayer_out: int = 0  # Dlayer events fed into Alayer
    events_out: int = 0  # Player events
    bad_time: int = 0  # t outside ±T_LIMIT µs: malformed, dropped

    @property
    def reduction(self) -> float:
        """Fraction of input events removed (1 − out/in); may be negative with DL fan-out."""
        return 1.0 - self.events_out / self.events_in if self.events_in else 0.0


# --------------------------------------------------------------------------------------------
# The kernel's state: ONE flat int64 array per filter (one argument to dispatch, one base
# pointer in the loops), laid out as
#
#   [0, 32)      header: the parameters in _PARAM_ORDER, sensor and layout constants, the
#                division constants (_H_*) and the counters (_C_*)
#   [32, 864)    three unit tables (_T_*), 256 entries each (_unit_table), and the 64-entry
#                table of fan-out slot -> (dx, dy) offsets (_T_XY)
#   [_D0, ...)   Dlayer units, then Alayer units (channel-major, then row-major: y · (W−2) + x),
#                then the per-chunk scratch of Dlayer events that fired (input indices)
#
# A unit is one word LT << 5 | f << 4 | potential (f: junk, the fire flag of the unit's last
# input, never read). That is exact because
#   - a stored potential is below a threshold ≤ 10, so 0..9: 4 bits;
#   - LT ≥ 0 always: units start at LT = 0 and LT only moves forward (a late event leaves it);
#     and LT < T_LIMIT = 2^58 µs (±9 000 years around the epoch; events outside are counted in
#     `bad_time` and dropped), so LT << 5 fits an int64 and so does AT − LT.
# One word per unit keeps both layers (2 × 126² × 8 B = 254 KiB at 128×128) in the L2 cache and
# lets the kernel update three adjacent Alayer units in one vector (ldsi_intrinsics.alayer_row).
#
# Two forms of the unit rule, the same results (tests/cn_camera checks both against the literal
# reference): the general one, and an ordered one for chunks whose events are in time order and
# no earlier than any LT (checked per chunk of _CHUNK events: `_ordered`), which is every chunk
# of a sensor's stream; there AT ≥ LT for every input, so max(DT, 0) and "LT stays" drop out,
# and the word is simply AT << 5 | potential.
#
# Where the former kernels lost their time (docs/bench_ldsi.md): LLVM's x86 cmov conversion
# turning the rule's min / max / select into mispredicted branches; large outputs regrown by
# copying; an atomic reference count increment and decrement per Dlayer event (numba's, for an
# array passed into an inlined function or a record taken from a record array); and a table
# lookup per unit where lanes can do the arithmetic.

T_LIMIT = 1 << 58

_H_W, _H_H, _H_SPLIT, _H_SIZE, _H_FIRED, _H_CHUNK, _H_FLOOR = range(9, 16)
_C0 = 16
_C_IN, _C_OUTSIDE, _C_BORDER, _C_DOUT, _C_OUT, _C_BADT = range(_C0, _C0 + 6)
_H_MAG, _H_BIAS, _H_M32, _H_SHIFT, _H_CAP = range(22, 27)
_T_D, _T_AC, _T_AN = 32, 32 + 256, 32 + 512  # Dlayer (ERCO), Alayer own (ERCN), neighbour (ERNC)
_T_XY = 32 + 768  # slot -> dx | dy << 16 of the fan-out (slots row by row, 64 at most)
_D0 = _T_XY + 64
_CHUNK = 4096  # events per chunk: their fired indices (32 KiB) stay in L1/L2
_SMALL = 1 << 16  # batches with at most this many possible outputs: the small-batch path
_ARENA = 1 << 16  # records per arena of the small-batch path's outputs
_ALL = np.uint64(2**64 - 1)
_NONE = np.uint64(0)
_SLACK = 3  # records after the last one a kernel may fill: _emit and _emit_mask write ahead
_ES = EVENT_DTYPE.itemsize  # 13: t at 0, x at 8, y at 10, p at 12 (packed)

#: the decay counts at most this many whole MTRs: a stored potential ≤ 9 is gone after 10 with
#: any DERP/DERC ≥ 1 (and with 0 nothing decays at all); the kernel clamps at 15, the table's
#: size, whose entries 10..15 are all the same
_MAX_MTRS = 10


def _unit_table(weight: int, threshold: int, decrement: int) -> np.ndarray:
    """The unit rule after the division, as a table over (stored potential, whole MTRs).

    Entry (p << 4) | k = the new stored potential | (fired << 4) for a unit holding p that gets
    `weight` after k ≥ 0 whole MTRs (k ≤ 15, the kernel's clamp; p ≥ 10 is never looked up but
    filled by the same rule). One L1 load replaces multiply, subtract, floor, add, compare and
    select, and leaves nothing for the compiler to turn back into a data-dependent branch.
    """
    p = np.arange(16)[:, None]
    k = np.arange(16)[None, :]
    after = np.maximum(p - k * decrement, 0) + weight
    fired = after >= threshold
    return (np.where(fired, 0, after) | (fired.astype(np.int64) << 4)).astype(np.int64).ravel()


def _division(mtr: int) -> tuple[int, int, int, int]:
    """Constants that divide DT by MTR without a division: (mag, bias, m32, shift).

    Scalar path: whole = min(floor((DT + bias) · mag / 2^64), 15) with mag = ceil(2^64 / MTR),
    bias 0 (MTR ≥ 2). It is never below DT // MTR and exceeds DT / MTR by less than
    DT / 2^64; for DT // MTR ≤ 9 (DT < 10 MTR) that is < 10 MTR / 2^64 < 1 / MTR (10 MTR² < 2^64),
    less than the distance of a non-integer DT / MTR to the next integer, so the floor is
    exact; from 10 on every value means the same (the table). MTR = 1 has no 64-bit mag:
    mag = 2^64 − 1 with bias 1 gives floor((DT + 1)(1 − 2^-64)) = DT.

    Vector path (32-bit lane products): whole = (min(DT, 15 MTR) · m32) >> shift with the
    smallest shift for which 2^shift > 16 MTR² and m32 = ceil(2^shift / MTR): the excess is below
    15 MTR / 2^shift < 1 / MTR, so exact for DT ≤ 15 MTR, and m32 ≤ 32 MTR + 1 < 2^32 and
    15 MTR < 2^32 for every MTR up to its limit (6e7).
    """
    if mtr == 1:
        mag, bias = 2**64 - 1, 1
    else:
        mag, bias = -(-(2**64) // mtr), 0
    shift = (16 * mtr * mtr).bit_length()  # 2^shift > 16 MTR²
    m32 = -(-(1 << shift) // mtr)
    assert m32 < 2**32 and 15 * mtr < 2**32
    return mag, bias, m32, shift


def _xy_table(dl: int) -> np.ndarray:
    """Fan-out slot s (row by row: s = (dy + DL) · (2 DL + 1) + dx + DL) -> dx + DL | dy + DL << 16,
    added to the packed x | y << 16 of the Player record (`_emit`)."""
    side = 2 * dl + 1
    tab = np.zeros(64, np.int64)
    s = np.arange(min(side * side, 64))
    tab[s] = s % side + ((s // side) << 16)
    return tab


# numba options of every kernel function: no bounds checks (indices are computed in range by
# construction and the hypothesis tests check it against the reference), no division-by-zero
# branches; no fastmath (nothing here is floating point).
_FAST = dict(boundscheck=False, error_model="numpy")


@numba.njit(**_FAST)
def _unit(S, u, at, at5, atb, tab, mag, ORDERED):
    """The unit rule (module docstring) on the unit word S[u]; returns its table entry (new
    potential | fired << 4).

    Branch-free by construction (a mispredicted branch per unit cost more than the rule), and
    integer only: DT divided by MTR as the high word of DT · mag (`_division`), clamped to 15 by
    a cmov, then one lookup in the unit table `tab` (_unit_table). ORDERED (a compile-time
    constant): the chunk's inputs are in time order, AT ≥ LT (see "The kernel's state"), and
    atb = AT + bias, at5 = AT << 5. Otherwise DT is floored at 0 by a sign mask (a late event
    decays nothing) and LT moves to LT + max(DT, 0).
    """
    w = S[u]
    lt = w >> 5
    if ORDERED:
        whole = umin(mulhi(np.uint64(atb - lt), mag), np.uint64(15))
        kf = S[np.uint64(tab + ((w & 15) << 4)) + whole]
        S[u] = at5 | kf
    else:
        d = at - lt
        d = d & ~(d >> 63)  # max(DT, 0)
        whole = umin(mulhi(np.uint64(d + (atb - at)), mag), np.uint64(15))
        kf = S[np.uint64(tab + ((w & 15) << 4)) + whole]
        S[u] = ((lt + d) << 5) | kf
    return kf


@numba.njit(inline="always", **_FAST)
def _ordered(E, S, start, stop):
    """Whether ev[start:stop] can take the ordered unit rule: times non-decreasing, the first no
    earlier than every LT (S[_H_FLOOR] bounds them), the last inside T_LIMIT. One load and
    compare per event; it lets the Dlayer skip the time-range test and every unit skip the
    late-event handling."""
    prev = S[_H_FLOOR]
    late = np.int64(0)
    for i in range(start, stop):
        t = load64(E, np.uint64(i * _ES))
        late |= np.int64(t < prev)
        prev = t
    return (late == 0) & (prev < T_LIMIT)


@numba.njit(inline="never", **_FAST)
def _count_if_bad(E, S, i, iw, ih):
    """Count an event with no Dlayer unit: outside the sensor, a bad time or on the border."""
    off = np.uint64(i * _ES)
    ux = load16(E, off + np.uint64(8)) - 1
    uy = load16(E, off + np.uint64(10)) - 1
    if ux < -1 or uy < -1 or ux > iw or uy > ih:
        S[_C_OUTSIDE] += 1
    elif np.uint64(load64(E, off) + T_LIMIT) >= np.uint64(2 * T_LIMIT):
        S[_C_BADT] += 1
    elif ux < 0 or uy < 0 or ux >= iw or uy >= ih:
        S[_C_BORDER] += 1


@numba.njit(inline="always", **_FAST)
def _dlayer_pass(E, S, start, stop, mag, bias, ORDERED, SPLIT):
    """The Dlayer over ev[start:stop]; the input indices of the events that fired go to the
    fired scratch, compacted without a branch (always store, advance by the fire flag).
    Returns how many fired. SPLIT (compile-time): the ON channel has its own units."""
    iw = S[_H_W] - 2
    ih = S[_H_H] - 2
    on_base = (iw * ih) & S[_H_SPLIT]  # the ON channel's offset (0 without split polarity)
    scratch = np.uint64(S[_H_FIRED])
    if S[0] == 0:  # ERCO = 0: no connection, the Dlayer gets no input at all
        for i in range(start, stop):
            _count_if_bad(E, S, i, iw, ih)
        return 0
    m = np.uint64(0)
    uiw, uih = np.uint64(iw), np.uint64(ih)
    for i in range(start, stop):
        off = np.uint64(i * _ES)
        ux = load16(E, off + np.uint64(8)) - 1
        uy = load16(E, off + np.uint64(10)) - 1
        at = load64(E, off)
        # one unsigned compare per test and one branch for all (rare, so predicted)
        if ORDERED:  # the chunk's times are all valid (_ordered)
            bad = (np.uint64(ux) >= uiw) | (np.uint64(uy) >= uih)
        else:
            bad = ((np.uint64(ux) >= uiw) | (np.uint64(uy) >= uih)
                   | (np.uint64(at + T_LIMIT) >= np.uint64(2 * T_LIMIT)))
        if bad:
            _count_if_bad(E, S, i, iw, ih)
            continue
        u = _D0 + uy * iw + ux
        if SPLIT:
            u += on_base & -np.int64(load8(E, off + np.uint64(12)) > 0)
        S[scratch + m] = i
        m += np.uint64(_unit(S, np.uint64(u), at, at << 5, at + bias, _T_D, mag, ORDERED) >> 4)
    return np.int64(m)


@numba.njit(**_FAST)
def _emit(O, Src, src_mask, j, at, base, slot_xy, k):
    """Player record j: time `at` and the packed x | y << 16 | p << 32 (`base` + the slot's
    offset) as two 8-byte stores; the second one runs 3 bytes into record j + 1, which its own
    time store overwrites later (the buffers have _SLACK records at the end)."""
    o = np.uint64(j * _ES)
    store64(O, o, at)
    store64(O, o + np.uint64(8), base + slot_xy)
    Src[np.uint64(j) & src_mask] = k


@numba.njit(**_FAST)
def _emit_mask(S, O, Src, src_mask, j, mask, at, base, k):
    """The Player events of one fan-out, a bit per fired slot in `mask`; returns the new j.

    How many fire is data (0 to 4 for most Dlayer events of the presets), so a loop over the
    set bits mispredicts its exit about once per Dlayer event. The first three records are
    therefore written unconditionally (a slot of an empty mask reads the table's entry 64, the
    first Dlayer word: a junk record beyond j, overwritten later or left in the slack) and j
    advances by how many were real; only a fourth and later fired slot takes the loop.
    """
    xy = np.uint64(_T_XY)
    m1 = mask & (mask - np.uint64(1))
    m2 = m1 & (m1 - np.uint64(1))
    _emit(O, Src, src_mask, j, at, base, S[xy + lowest_bit_or_width(mask)], k)
    _emit(O, Src, src_mask, j + 1, at, base, S[xy + lowest_bit_or_width(m1)], k)
    _emit(O, Src, src_mask, j + 2, at, base, S[xy + lowest_bit_or_width(m2)], k)
    j += np.int64(mask != 0) + np.int64(m1 != 0) + np.int64(m2 != 0)
    rest = m2 & (m2 - np.uint64(1))
    while rest:
        _emit(O, Src, src_mask, j, at, base, S[xy + lowest_bit(rest)], k)
        rest &= rest - np.uint64(1)
        j += 1
    return j


@numba.njit(inline="always", **_FAST)
def _alayer_layout(S):
    """What both Alayer passes read of the header: inner width and height, one channel's units,
    the split-polarity mask, where the fired scratch and the Alayer units start."""
    iw = S[_H_W] - 2
    ih = S[_H_H] - 2
    return iw, ih, iw * ih, S[_H_SPLIT], S[_H_FIRED], _D0 + S[_H_SIZE]


@numba.njit(inline="always", **_FAST)
def _fired_event(E, S, q, iw, plane, split, fired0, a0):
    """The q-th Dlayer event of the fired scratch: its input index k, x, y, time AT, polarity,
    unit coordinates, AT << 5 and c, its own Alayer unit (on the ON channel's units for an ON
    event under split polarity)."""
    k = S[np.uint64(fired0 + q)]
    off = np.uint64(k * _ES)
    x = load16(E, off + np.uint64(8))
    y = load16(E, off + np.uint64(10))
    at = load64(E, off)
    pol = load8(E, off + np.uint64(12))
    ux = x - 1
    uy = y - 1
    at5 = at << 5
    c = a0 + (plane & -(split & np.int64(pol > 0))) + uy * iw + ux
    return k, x, y, at, pol, ux, uy, at5, c


@numba.njit(inline="always", **_FAST)
def _alayer_pass(E, S, m, O, Src, src_mask, j, mag, bias, DL, ORDERED):
    """The Alayer fan-out of the m Dlayer events in the fired scratch and their Player events,
    appended to the outputs from j; returns the new j.

    DL is a compile-time constant for the common radii (0, 1, 2: the neighbourhood loops are
    unrolled) or the runtime value. Each neighbourhood's fire flags are gathered into a bit
    mask and the Player events written for the set bits only, lowest first, which is row by
    row (y, then x); for DL > 3 the mask would not fit 64 bits and every slot writes its
    candidate and advances by its flag instead.
    """
    iw, ih, plane, split, fired0, a0 = _alayer_layout(S)
    own = S[1] != 0  # ERCN
    nbr = S[2] != 0  # ERNC
    inner_w = np.uint64(max(iw - 2 * DL, 0))
    inner_h = np.uint64(max(ih - 2 * DL, 0))
    for q in range(m):
        k, x, y, at, pol, ux, uy, at5, c = _fired_event(E, S, q, iw, plane, split, fired0, a0)
        atb = at + bias
        # the whole neighbourhood is inner: no clipping tests per slot
        inside = (np.uint64(ux - DL) < inner_w) & (np.uint64(uy - DL) < inner_h)
        base = (x - DL) + ((y - DL) << 16) + (pol << 32)
        if DL <= 3:
            mask = np.uint64(0)
            slot = np.uint64(0)
            if inside:  # unrolled straight code with DL a constant
                for dy in range(-DL, DL + 1):
                    for dx in range(-DL, DL + 1):
                        if dy == 0 and dx == 0:
                            if own:
                                kf = _unit(S, np.uint64(c), at, at5, atb, _T_AC, mag, ORDERED)
                                mask |= np.uint64(kf >> 4) << slot
                        elif nbr:
                            kf = _unit(S, np.uint64(c + dy * iw + dx), at, at5, atb, _T_AN, mag,
                                       ORDERED)
                            mask |= np.uint64(kf >> 4) << slot
                        slot += np.uint64(1)
            else:  # clipped to the inner region, never wrapped
                for dy in range(-DL, DL + 1):
                    for dx in range(-DL, DL + 1):
                        if np.uint64(ux + dx) < np.uint64(iw) and np.uint64(uy + dy) < np.uint64(ih):
                            if dy == 0 and dx == 0:
                                if own:
                                    kf = _unit(S, np.uint64(c), at, at5, atb, _T_AC, mag,
                                               ORDERED)
                                    mask |= np.uint64(kf >> 4) << slot
                            elif nbr:
                                kf = _unit(S, np.uint64(c + dy * iw + dx), at, at5, atb, _T_AN,
                                           mag, ORDERED)
                                mask |= np.uint64(kf >> 4) << slot
                        slot += np.uint64(1)
            j = _emit_mask(S, O, Src, src_mask, j, mask, at, base, k)
        else:
            slot = 0
            for dy in range(-DL, DL + 1):
                for dx in range(-DL, DL + 1):
                    if inside or (np.uint64(ux + dx) < np.uint64(iw)
                                  and np.uint64(uy + dy) < np.uint64(ih)):
                        f = 0
                        if dy == 0 and dx == 0:
                            if own:
                                f = _unit(S, np.uint64(c), at, at5, atb, _T_AC, mag,
                                          ORDERED) >> 4
                        elif nbr:
                            f = _unit(S, np.uint64(c + dy * iw + dx), at, at5, atb, _T_AN, mag,
                                      ORDERED) >> 4
                        _emit(O, Src, src_mask, j, at, base, (dx + DL) + ((dy + DL) << 16), k)
                        j += f
                    slot += 1
    return j


@numba.njit(inline="always", **_FAST)
def _alayer_pass_rows(E, S, m, O, Src, src_mask, j, mag, bias):
    """_alayer_pass for DL = 1 on an ordered chunk with ERCN and ERNC both non-zero (every
    preset): an inner 3×3 neighbourhood is three alayer_row vector updates; a clipped one (at
    the sensor's edge) goes through the scalar rule."""
    iw, ih, plane, split, fired0, a0 = _alayer_layout(S)
    ercn = S[1]
    ernc = S[2]
    tm1 = S[4] - 1  # TNE − 1
    derc = S[7]
    cap = S[_H_CAP]
    m32 = S[_H_M32]
    shift = S[_H_SHIFT]
    inner_w = np.uint64(max(iw - 2, 0))
    inner_h = np.uint64(max(ih - 2, 0))
    for q in range(m):
        k, x, y, at, pol, ux, uy, at5, c = _fired_event(E, S, q, iw, plane, split, fired0, a0)
        if (np.uint64(ux - 1) < inner_w) & (np.uint64(uy - 1) < inner_h):
            mask = np.uint64(
                alayer_row(S, c - iw - 1, at, at5, cap, m32, shift, ernc, ernc, ernc, tm1, derc)
                | (alayer_row(S, c - 1, at, at5, cap, m32, shift, ernc, ercn, ernc, tm1,
                              derc) << 3)
                | (alayer_row(S, c + iw - 1, at, at5, cap, m32, shift, ernc, ernc, ernc, tm1,
                              derc) << 6))
        else:
            atb = at + bias
            mask = np.uint64(0)
            slot = np.uint64(0)
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    if np.uint64(ux + dx) < np.uint64(iw) and np.uint64(uy + dy) < np.uint64(ih):
                        tab = _T_AC if dy == 0 and dx == 0 else _T_AN
                        kf = _unit(S, np.uint64(c + dy * iw + dx), at, at5, atb, tab, mag, True)
                        mask |= np.uint64(kf >> 4) << slot
                    slot += np.uint64(1)
        base = (x - 1) + ((y - 1) << 16) + (pol << 32)
        j = _emit_mask(S, O, Src, src_mask, j, mask, at, base, k)
    return j


# The passes specialised (DL, ordered, split polarity as compile-time constants), each compiled
# once and called once per chunk: a handful of functions instead of every combination inlined
# into one kernel per DL, which took minutes to compile.


@numba.njit(cache=True, **_FAST)
def _dlayer_ordered(E, S, start, stop, mag, bias):
    return _dlayer_pass(E, S, start, stop, mag, bias, True, False)


@numba.njit(cache=True, **_FAST)
def _dlayer_ordered_split(E, S, start, stop, mag, bias):
    return _dlayer_pass(E, S, start, stop, mag, bias, True, True)


@numba.njit(cache=True, **_FAST)
def _dlayer_general(E, S, start, stop, mag, bias):
    return _dlayer_pass(E, S, start, stop, mag, bias, False, True)


@numba.njit(cache=True, **_FAST)
def _alayer_rows(E, S, m, O, Src, src_mask, j, mag, bias):
    return _alayer_pass_rows(E, S, m, O, Src, src_mask, j, mag, bias)


@numba.njit(cache=True, **_FAST)
def _alayer_0(E, S, m, O, Src, src_mask, j, mag, bias, ordered):
    if ordered:
        return _alayer_pass(E, S, m, O, Src, src_mask, j, mag, bias, 0, True)
    return _alayer_pass(E, S, m, O, Src, src_mask, j, mag, bias, 0, False)


@numba.njit(cache=True, **_FAST)
def _alayer_1(E, S, m, O, Src, src_mask, j, mag, bias, ordered):
    if ordered:
        return _alayer_pass(E, S, m, O, Src, src_mask, j, mag, bias, 1, True)
    return _alayer_pass(E, S, m, O, Src, src_mask, j, mag, bias, 1, False)


@numba.njit(cache=True, **_FAST)
def _alayer_2(E, S, m, O, Src, src_mask, j, mag, bias, ordered):
    if ordered:
        return _alayer_pass(E, S, m, O, Src, src_mask, j, mag, bias, 2, True)
    return _alayer_pass(E, S, m, O, Src, src_mask, j, mag, bias, 2, False)


@numba.njit(cache=True, **_FAST)
def _alayer_n(E, S, m, O, Src, src_mask, j, mag, bias, ordered):
    dl = S[8]
    if ordered:
        return _alayer_pass(E, S, m, O, Src, src_mask, j, mag, bias, dl, True)
    return _alayer_pass(E, S, m, O, Src, src_mask, j, mag, bias, dl, False)


@numba.njit(cache=True, **_FAST)
def _ldsi_batch(ev, first, st, out, src, src_mask, j):
    """Both passes over ev[first:], chunk by chunk, appending to out/src from j.

    Stops before a chunk whose outputs (at most its events × fan-out) might not fit out (less
    its _SLACK records) and returns (j, index of that chunk's first event), n when all is
    done: the caller grows the buffers and calls again, so no chunk is ever left half done.
    src[j & src_mask]: a mask of 0 writes every source index to src[0] (the caller did not ask
    for them), without a branch.
    """
    n = ev.shape[0]
    E = record_bytes(ev)
    S = words(st)
    O = record_bytes(out)
    Src = words(src)
    mag = np.uint64(S[_H_MAG])
    bias = S[_H_BIAS]
    chunk = S[_H_CHUNK]
    split = S[_H_SPLIT] != 0
    dl = S[8]
    rows = dl == 1 and S[1] != 0 and S[2] != 0  # ERCN, ERNC: alayer_row takes both
    fan = (2 * dl + 1) ** 2
    room = out.shape[0] - _SLACK
    for start in range(first, n, chunk):
        stop = min(start + chunk, n)
        if j + (stop - start) * fan > room:
            return j, start
        j0 = j
        ordered = _ordered(E, S, start, stop)
        if not ordered:
            m = _dlayer_general(E, S, start, stop, mag, bias)
        elif split:
            m = _dlayer_ordered_split(E, S, start, stop, mag, bias)
        else:
            m = _dlayer_ordered(E, S, start, stop, mag, bias)
        if ordered and rows:
            j = _alayer_rows(E, S, m, O, Src, src_mask, j, mag, bias)
        elif dl == 1:
            j = _alayer_1(E, S, m, O, Src, src_mask, j, mag, bias, ordered)
        elif dl == 0:
            j = _alayer_0(E, S, m, O, Src, src_mask, j, mag, bias, ordered)
        elif dl == 2:
            j = _alayer_2(E, S, m, O, Src, src_mask, j, mag, bias, ordered)
        else:
            j = _alayer_n(E, S, m, O, Src, src_mask, j, mag, bias, ordered)
        if ordered:
            S[_H_FLOOR] = load64(E, np.uint64((stop - 1) * _ES))
        else:
            floor = S[_H_FLOOR]  # a bound on every LT: the latest valid time seen
            for i in range(start, stop):
                t = load64(E, np.uint64(i * _ES))
                if floor < t < T_LIMIT:
                    floor = t
            S[_H_FLOOR] = floor
        S[_C_IN] += stop - start
        S[_C_DOUT] += m
        S[_C_OUT] += j - j0
    return j, n


@numba.njit(cache=True, **_FAST)
def _ldsi_small(ev, st, out, src, src_mask, j):
    """A small batch into out/src from j, which has room for its every possible output: the
    new j (one integer back, nothing for numba to box)."""
    j, _ = _ldsi_batch(ev, np.int64(0), st, out, src, src_mask, j)
    return j


# --------------------------------------------------------------------------------------------
# The filter object the CN and the offline tool use


def as_events(events: Any) -> np.ndarray:
    """Events as a contiguous EVENT_DTYPE array (converting field-compatible arrays)."""
    arr = np.asarray(events)
    if arr.dtype == EVENT_DTYPE:
        return np.ascontiguousarray(arr)
    names = arr.dtype.names or ()
    missing = [n for n in EVENT_DTYPE.names if n not in names]
    if missing:
        raise TypeError(f"events need fields t, x, y, p (missing {', '.join(missing)})")
    out = np.empty(arr.shape[0], dtype=EVENT_DTYPE)
    for n in EVENT_DTYPE.names:
        out[n] = arr[n]
    return out


class _Arena:
    """Output buffers of the small-batch path: one large allocation cut into consecutive
    results, never reused, so a result stays valid while a caller holds it (a result keeps its
    arena alive). NumPy needs ~1 µs to allocate a small structured array and numba ~1.4 µs to
    hand one back; a slice of an arena costs a fraction of that, for 1 ms batches of ~40
    events the largest part of a call."""

    __slots__ = ("out", "pos", "size", "src")

    def __init__(self, need: int, with_source: bool) -> None:
        self.size = max(_ARENA, need)
        self.out = np.empty(self.size + _SLACK, EVENT_DTYPE)
        self.src = np.empty(self.size + _SLACK if with_source else 1, np.int64)
        self.pos = 0


class Ldsi:
    """Stateful LDSI filter: feed it batches in time order, get Player events back.

    Sensor size is fixed for the object's life (it sizes the layers); parameters are not.
    """

    def __init__(self, params: LdsiParams | None = None, width: int = 128, height: int = 128,
                 split_polarity: bool = False) -> None:
        if width < 3 or height < 3 or width > 32767 or height > 32767:
            raise ValueError(f"sensor {width}x{height}: each side must be 3..32767 pixels")
        self.width = int(width)
        self.height = int(height)
        self.split_polarity = bool(split_polarity)
        self._plane = (self.width - 2) * (self.height - 2)
        size = (2 if self.split_polarity else 1) * self._plane
        self._size = size
        # + _CHUNK: the fired scratch, which also gives alayer_row's fourth lane a word to
        # read past the last unit
        st = np.zeros(_D0 + 2 * size + _CHUNK, dtype=np.int64)
        st[_H_W] = self.width
        st[_H_H] = self.height
        st[_H_SPLIT] = -1 if self.split_polarity else 0  # a mask: plane & split
        st[_H_SIZE] = size
        st[_H_FIRED] = _D0 + 2 * size
        st[_H_CHUNK] = _CHUNK
        self._state = st
        self._rate = 1.0  # output events per input event, for sizing the output buffers
        self._dtype_ok = EVENT_DTYPE
        self._arena: _Arena | None = None
        self._arena_src: _Arena | None = None
        self.set_params(params if params is not None else LdsiParams())

    @property
    def params(self) -> LdsiParams:
        return self._params

    def set_params(self, params: LdsiParams | None = None, **changes: int) -> LdsiParams:
        """Swap parameters while running (state kept); returns the parameters now in force."""
        new = params if params is not None else self._params
        if changes:
            new = new.replace(**changes)
        st = self._state
        st[:9] = new.as_array()
        st[_T_D:_T_D + 256] = _unit_table(new.ERCO, new.TCE, new.DERP)
        st[_T_AC:_T_AC + 256] = _unit_table(new.ERCN, new.TNE, new.DERC)
        st[_T_AN:_T_AN + 256] = _unit_table(new.ERNC, new.TNE, new.DERC)
        st[_T_XY:_T_XY + 64] = _xy_table(new.DL)
        mag, bias, m32, shift = _division(new.MTR)
        st[_H_MAG] = np.array(mag, np.uint64).view(np.int64)
        st[_H_BIAS] = bias
        st[_H_M32] = m32
        st[_H_SHIFT] = shift
        st[_H_CAP] = 15 * new.MTR
        self._params = new
        self._fan = (2 * new.DL + 1) ** 2
        return new

    def reset(self) -> None:
        """Forget all potentials, timestamps and counters (as after power-up)."""
        self._state[_C0:_C0 + 6] = 0
        self._state[_H_FLOOR] = 0
        self._state[_D0:] = 0

    def potentials(self, channel: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the Dlayer and Alayer potentials as (H−2, W−2) images (unit (x−1, y−1)).

        For the HMI and for tests; channel 1 is the ON layer set when split_polarity is on.
        A stored potential is the value after the unit's last input: decay is applied lazily,
        at the next input, as the rule says.
        """
        shape = (self.height - 2, self.width - 2)
        d = _D0 + channel * self._plane
        a = d + self._size
        st = self._state
        return ((st[d:d + self._plane] & 15).reshape(shape),
                (st[a:a + self._plane] & 15).reshape(shape))

    def last_times(self, channel: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the Dlayer and Alayer LTs (µs) as (H−2, W−2) images, like potentials()."""
        shape = (self.height - 2, self.width - 2)
        d = _D0 + channel * self._plane
        a = d + self._size
        st = self._state
        return ((st[d:d + self._plane] >> 5).reshape(shape),
                (st[a:a + self._plane] >> 5).reshape(shape))

    @property
    def stats(self) -> LdsiStats:
        c = self._state[_C0:_C0 + 6].tolist()
        return LdsiStats(*c)

    def process(self, events: np.ndarray) -> np.ndarray:
        """Filter one batch; returns the Player events (EVENT_DTYPE)."""
        if type(events) is not np.ndarray or events.dtype is not self._dtype_ok \
                or not events.flags.c_contiguous:
            events = self._checked(events)
        need = events.shape[0] * self._fan
        if need > _SMALL:
            return self._run(events, False)[0]
        a = self._arena
        if a is None or a.pos + need > a.size:
            a = self._arena = _Arena(need, False)
        pos = a.pos
        a.pos = _small_call(events, self._state, a.out, a.src, _NONE, pos)
        return a.out[pos:a.pos]

    def process_with_source(self, events: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Filter one batch; also return, per output, the index of the input that caused it."""
        if type(events) is not np.ndarray or events.dtype is not self._dtype_ok \
                or not events.flags.c_contiguous:
            events = self._checked(events)
        need = events.shape[0] * self._fan
        if need > _SMALL:
            return self._run(events, True)
        a = self._arena_src
        if a is None or a.pos + need > a.size:
            a = self._arena_src = _Arena(need, True)
        pos = a.pos
        a.pos = _small_call(events, self._state, a.out, a.src, _ALL, pos)
        return a.out[pos:a.pos], a.src[pos:a.pos]

    def _checked(self, events: Any) -> np.ndarray:
        """as_events, remembering a dtype object found equal to EVENT_DTYPE: comparing
        structured dtypes costs ~1 µs, an identity test nothing (batches cut from one array
        share its dtype object)."""
        events = as_events(events)
        self._dtype_ok = events.dtype
        return events

    def _run(self, events: np.ndarray, with_source: bool) -> tuple[np.ndarray, np.ndarray]:
        """A large batch: one kernel call, rarely more (when the output outgrows its buffer).

        The output buffers are allocated here, by NumPy, not in the kernel: NumPy asks for
        transparent huge pages on large buffers (first-touch page faults on 4 KiB pages, and
        regrowing from a guess of n/2, were a third of the time on the bench). Their size is a
        guess from the output rate so far (at least one chunk's worst case), so they rarely
        grow; the result is a view of the used part.
        """
        n = events.shape[0]
        st = self._state
        fan = self._fan
        room = int(n * self._rate) + min(n, _CHUNK) * fan + 16
        out = np.empty(room + _SLACK, EVENT_DTYPE)
        src = np.empty(room + _SLACK if with_source else 1, np.int64)
        mask = _ALL if with_source else _NONE
        j, done = _ldsi_batch(events, 0, st, out, src, mask, 0)
        while done < n:
            room = 2 * room + min(n, _CHUNK) * fan
            grown = np.empty(room + _SLACK, EVENT_DTYPE)
            grown[:j] = out[:j]
            out = grown
            if with_source:
                grown_src = np.empty(room + _SLACK, np.int64)
                grown_src[:j] = src[:j]
                src = grown_src
            j, done = _ldsi_batch(events, done, st, out, src, mask, j)
        if n >= _CHUNK:  # learn the output rate from big batches only (cheap to get wrong)
            self._rate = 1.25 * j / n
        return out[:j], src[:j]


def _small_entry():
    """_ldsi_small's compiled entry point for the one argument signature process() passes
    (contiguous EVENT_DTYPE events, int64 state, arena buffers, uint64 mask, int64 position):
    calling it skips numba's dispatch (argument typing and overload lookup, ~0.6 µs of a 1 ms
    batch's few µs). process() checks the arguments' types itself; falls back to the dispatcher
    where numba does not expose the entry point."""
    ev = np.zeros(1, EVENT_DTYPE)
    st = np.zeros(1, np.int64)
    sig = tuple(numba.typeof(a) for a in (ev, st, ev, st, _NONE, np.int64(0)))
    try:
        _ldsi_small.compile(sig)
        return _ldsi_small.overloads[sig].entry_point
    except (AttributeError, KeyError, TypeError):
        return _ldsi_small


def _small_call(ev, st, out, src, mask, pos):
    """First call: find the entry point (compiling or loading the kernel), then use it."""
    global _small_call
    _small_call = _small_entry()
    return _small_call(ev, st, out, src, mask, pos)


def warm_up() -> None:
    """Compile (or load from cache) the kernels now, so the first real batch is not late:
    the small- and the large-batch path, each for writable and for read-only events (a batch
    decoded from zenoh is a read-only view, which numba compiles apart; the light switching on
    sends one large enough for the large path, whose first call in the loop held the camera
    node 15 ms with the cache, 1 s without)."""
    f = Ldsi(width=8, height=8)
    ev = np.zeros(4, dtype=EVENT_DTYPE)
    ev["x"] = 3
    ev["y"] = 3
    ev["t"] = np.arange(4)
    for batch in (ev, np.frombuffer(ev.tobytes(), dtype=EVENT_DTYPE)):
        f.process(batch)  # the small-batch paths
        f.process_with_source(batch)
        f._run(batch, False)  # the large-batch path
