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

- Event times must lie within ±T_LIMIT = 2^59 µs (the packed state below needs it); an event
  outside is malformed: counted in `LdsiStats.bad_time` and dropped.

The per-event work is one precompiled numba kernel over a whole batch; Python runs once per batch
(a few µs: the CN calls it once per 1 ms of events). How it is fast, and stays exact: one flat
int64 state array (a unit is one word, LT << 4 | potential), the unit rule as a table lookup, no
data-dependent branches per unit, the DL fan-out unrolled for DL 0/1/2; see "The kernel's state"
and `_unit` below, and docs/bench_ldsi.md for the figures.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Mapping

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.core.extending import intrinsic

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
#   [0, 16)      header: the parameters in _PARAM_ORDER, then sensor and layout constants (_H_*)
#   [16, 24)     counters (_C_*)
#   [24, 24+768) three unit tables (_T_*), 256 entries each, see _unit_table
#   [_D0, ...)   Dlayer units, then Alayer units (channel-major, then row-major: y · (W−2) + x),
#                then the per-chunk scratch of Dlayer events that fired (input indices)
#
# A unit is one word (LT << 4) | potential. That is exact because
#   - a stored potential is below a threshold ≤ 10, so 0..9: 4 bits (it may reach 19 between
#     decay and the threshold test, but never in storage);
#   - LT is an event time; |t| < T_LIMIT = 2^59 µs (±18 000 years around the epoch; events
#     outside are counted in `bad_time` and dropped), so LT << 4 fits an int64 and so does
#     AT − LT.
# One word per unit halves the loads/stores of the former (potential, LT) pairs and keeps both
# layers (2 × 126² × 8 B = 254 KiB at 128×128) well inside the L2 cache. LT stays 64-bit: int32
# times relative to a base would need rebasing every 2^31 µs (36 min) for no fewer accesses.
#
# Where the former kernel lost its time (docs/bench_ldsi.md): LLVM's x86 cmov conversion had
# turned the rule's min / max / select into branches, which mispredict on plant-like data (its
# Dlayer pass alone took 14 ns per event, ~4 ns now), and large outputs were regrown by copying
# from a guess of n/2. Indices are unsigned where numba would otherwise add a fix-up for
# negative ones.

T_LIMIT = 1 << 59

_H_W, _H_H, _H_SPLIT, _H_SIZE, _H_FIRED, _H_CHUNK = range(9, 15)
_C0 = 16
_C_IN, _C_OUTSIDE, _C_BORDER, _C_DOUT, _C_OUT, _C_BADT = range(_C0, _C0 + 6)
_T_D, _T_AC, _T_AN = 24, 24 + 256, 24 + 512  # Dlayer (ERCO), Alayer own (ERCN), neighbour (ERNC)
_D0 = 24 + 768
_CHUNK = 4096  # events per chunk: their fired indices (32 KiB) stay in L1/L2
_SMALL = 1 << 16  # batches with at most this many possible outputs: buffers from the kernel
_ALL = np.uint64(2**64 - 1)
_NONE = np.uint64(0)

#: the decay counts at most this many whole MTRs: a stored potential ≤ 9 is gone after 10 with
#: any DERP/DERC ≥ 1 (and with 0 nothing decays at all)
_MAX_MTRS = 10


def _unit_table(weight: int, threshold: int, decrement: int) -> np.ndarray:
    """The unit rule after the division, as a table over (stored potential, whole MTRs).

    Entry (p << 4) | k = the new stored potential | (fired << 4) for a unit holding p that gets
    `weight` after k ≥ 0 whole MTRs (k ≤ 10; 11..15 and p ≥ 10 are never looked up but filled
    by the same rule). One L1 load replaces multiply, subtract, floor, add, compare and select,
    and leaves nothing for the compiler to turn back into a data-dependent branch.
    """
    p = np.arange(16)[:, None]
    k = np.arange(16)[None, :]
    after = np.maximum(p - k * decrement, 0) + weight
    fired = after >= threshold
    return (np.where(fired, 0, after) | (fired.astype(np.int64) << 4)).astype(np.int64).ravel()


# numba options of every kernel function: no bounds checks (indices are computed in range by
# construction and the hypothesis tests check it against the reference), no division-by-zero
# branches (MTR ≥ 1). No fastmath: the decay's float division must round as documented.
_FAST = dict(boundscheck=False, error_model="numpy")


@intrinsic
def _lowest_bit(typingctx, x):
    """Index of the lowest set bit of a non-zero unsigned integer (one tzcnt)."""
    if not isinstance(x, types.Integer):
        return None

    def codegen(context, builder, sig, args):
        return builder.cttz(args[0], ir.Constant(ir.IntType(1), 1))

    return x(x), codegen


@numba.njit(inline="always", **_FAST)
def _unit(st, u, at, tab, cap, mag):
    """The unit rule (module docstring) on unit word st[u]; returns 1 when it fires, else 0.

    Branch-free by construction (a mispredicted branch per unit cost more than the rule), and
    integer only (the float division it replaced, int -> double -> int on every unit, cost more
    than the multiply): DT is floored at 0 by a sign mask (a late event decays nothing and LT
    stays, as LT + max(DT, 0)), clamped to 10 MTR by a sign mask too, and divided by MTR as
    (DT · mag) >> 59 with mag = ceil(2^59 / MTR). That is exact here: DT · mag / 2^59 exceeds
    DT / MTR by less than DT / 2^59 ≤ 10 · MTR / 2^59 < 1.1e-9, and a non-integer quotient is at
    least 1 / MTR ≥ 1.6e-8 below the next integer (MTR ≤ 6e7), so the floor never moves; and
    DT · mag ≤ 10 · 2^59 + 10 · MTR < 2^63. The rest of the rule is one lookup in the unit table
    `tab` (_unit_table). tests/cn_camera checks the MTR boundaries up to the MTR limit.
    """
    w = st[u]
    lt = w >> 4
    d = at - lt
    d = d & ~(d >> 63)  # max(DT, 0)
    c = cap - d
    whole = ((d + (c & (c >> 63))) * mag) >> 59  # min(DT, 10 MTR) // MTR
    kf = st[np.uint64(tab + ((w & 15) << 4) + whole)]
    st[u] = ((lt + d) << 4) | (kf & 15)
    return kf >> 4


@numba.njit(inline="always", **_FAST)
def _dlayer_pass(ev, st, start, stop, capf, inv):
    """The Dlayer over ev[start:stop]; the input indices of the events that fired go to the
    fired scratch, compacted without a branch (always store, advance by the fire flag).
    Returns how many fired.

    The loop keeps few values live (the rare bad events count straight into the state's
    counters, the ON channel's offset is one mask): with more, the fired count was spilled to
    the stack and every event waited on its store and reload."""
    iw = st[_H_W] - 2
    ih = st[_H_H] - 2
    on_base = (iw * ih) & st[_H_SPLIT]  # the ON channel's offset (0 without split polarity)
    scratch = np.uint64(st[_H_FIRED])
    if st[0] == 0:  # ERCO = 0: no connection, the Dlayer gets no input at all
        for i in range(start, stop):
            _count_if_bad(ev[np.uint64(i)], st, iw, ih)
        return 0
    m = np.uint64(0)
    uiw, uih = np.uint64(iw), np.uint64(ih)
    for i in range(start, stop):
        e = ev[np.uint64(i)]
        ux = np.int64(e.x) - 1
        uy = np.int64(e.y) - 1
        at = e.t
        # one unsigned compare per test and one branch for all three (rare, so predicted)
        if ((np.uint64(ux) >= uiw) | (np.uint64(uy) >= uih)
                | (np.uint64(at + T_LIMIT) >= np.uint64(2 * T_LIMIT))):
            _count_if_bad(e, st, iw, ih)
            continue
        st[scratch + m] = i
        m += np.uint64(_unit(st, np.uint64(_D0 + (on_base & -np.int64(e.p > 0)) + uy * iw + ux),
                             at, _T_D, capf, inv))
    return np.int64(m)


@numba.njit(inline="never", **_FAST)
def _count_if_bad(e, st, iw, ih):
    """Count an event with no Dlayer unit: outside the sensor, a bad time or on the border."""
    ux = np.int64(e.x) - 1
    uy = np.int64(e.y) - 1
    if ux < -1 or uy < -1 or ux > iw or uy > ih:
        st[_C_OUTSIDE] += 1
    elif np.uint64(e.t + T_LIMIT) >= np.uint64(2 * T_LIMIT):
        st[_C_BADT] += 1
    elif ux < 0 or uy < 0 or ux >= iw or uy >= ih:
        st[_C_BORDER] += 1


@numba.njit(inline="always", **_FAST)
def _fan_inner(st, c, at, iw, own, nbr, capf, inv, DL):
    """Fire mask of a neighbourhood that is all inner units (the common case): no clipping
    test per slot, and with DL a constant the loops unroll into straight code."""
    mask = np.uint64(0)
    if nbr:
        slot = np.uint64(0)
        for dy in range(-DL, DL + 1):
            row = c + dy * iw
            for dx in range(-DL, DL + 1):
                if dy != 0 or dx != 0:
                    mask |= np.uint64(_unit(st, np.uint64(row + dx), at, _T_AN, capf, inv)) << slot
                slot += np.uint64(1)
    if own:
        mask |= np.uint64(_unit(st, np.uint64(c), at, _T_AC, capf, inv)) << np.uint64(
            DL * (2 * DL + 1) + DL)
    return mask


@numba.njit(inline="always", **_FAST)
def _fan_clipped(st, c, at, ux, uy, iw, ih, own, nbr, capf, inv, DL):
    """Fire mask of a neighbourhood that reaches past the inner region: clipped, not wrapped."""
    mask = np.uint64(0)
    slot = np.uint64(0)
    for dy in range(-DL, DL + 1):
        for dx in range(-DL, DL + 1):
            if np.uint64(ux + dx) < np.uint64(iw) and np.uint64(uy + dy) < np.uint64(ih):
                if dy == 0 and dx == 0:
                    if own:
                        mask |= np.uint64(_unit(st, np.uint64(c), at, _T_AC, capf, inv)) << slot
                elif nbr:
                    mask |= np.uint64(_unit(st, np.uint64(c + dy * iw + dx), at, _T_AN, capf,
                                            inv)) << slot
            slot += np.uint64(1)
    return mask


@numba.njit(inline="always", **_FAST)
def _alayer_pass(ev, st, m, out, src, src_mask, j, DL, capf, inv):
    """The Alayer fan-out of the m Dlayer events in the fired scratch and their Player events,
    appended to out/src from j; returns the new j.

    DL is a compile-time constant for the common radii (0, 1, 2: the neighbourhood loops are
    unrolled) or the runtime value. Each neighbourhood's fire flags are gathered into a bit
    mask and the Player events written for the set bits only, lowest first, which is row by
    row (y, then x); for DL > 3 the mask would not fit 64 bits and every slot writes its
    candidate and advances by its flag instead.
    """
    iw = st[_H_W] - 2
    ih = st[_H_H] - 2
    plane = iw * ih
    split = st[_H_SPLIT]
    fired0 = st[_H_FIRED]
    a0 = _D0 + st[_H_SIZE]
    own = st[1] != 0  # ERCN
    nbr = st[2] != 0  # ERNC
    side = 2 * DL + 1
    inner_w = np.uint64(max(iw - 2 * DL, 0))
    inner_h = np.uint64(max(ih - 2 * DL, 0))
    for q in range(m):
        k = st[np.uint64(fired0 + q)]
        e = ev[np.uint64(k)]
        ux = np.int64(e.x) - 1
        uy = np.int64(e.y) - 1
        at = e.t
        c = a0 + (plane & -(split & np.int64(e.p > 0))) + uy * iw + ux
        # the whole neighbourhood is inner: no clipping tests per slot
        inside = (np.uint64(ux - DL) < inner_w) & (np.uint64(uy - DL) < inner_h)
        if DL <= 3:
            if inside:
                mask = _fan_inner(st, c, at, iw, own, nbr, capf, inv, DL)
            else:
                mask = _fan_clipped(st, c, at, ux, uy, iw, ih, own, nbr, capf, inv, DL)
            if mask:
                x = np.int64(e.x) - DL
                y = np.int64(e.y) - DL
                p = e.p
                while mask:
                    s = np.int64(_lowest_bit(mask))
                    mask &= mask - np.uint64(1)
                    o = out[np.uint64(j)]
                    o.t = at
                    o.x = x + s % side
                    o.y = y + s // side
                    o.p = p
                    src[np.uint64(j) & src_mask] = k
                    j += 1
        else:
            for dy in range(-DL, DL + 1):
                for dx in range(-DL, DL + 1):
                    if inside or (np.uint64(ux + dx) < np.uint64(iw)
                                  and np.uint64(uy + dy) < np.uint64(ih)):
                        f = 0
                        if dy == 0 and dx == 0:
                            if own:
                                f = _unit(st, np.uint64(c), at, _T_AC, capf, inv)
                        elif nbr:
                            f = _unit(st, np.uint64(c + dy * iw + dx), at, _T_AN, capf, inv)
                        o = out[np.uint64(j)]
                        o.t = at
                        o.x = e.x + dx
                        o.y = e.y + dy
                        o.p = e.p
                        src[np.uint64(j) & src_mask] = k
                        j += f
    return j


@numba.njit(inline="always", **_FAST)
def _batch(ev, first, st, out, src, src_mask, j, DL):
    """Both passes over ev[first:], chunk by chunk, appending to out/src from j.

    Stops before a chunk whose outputs (at most its events × fan-out) might not fit out and
    returns (j, index of that chunk's first event), n when all is done: the caller grows the
    buffers and calls again, so no chunk is ever left half done. src[j & src_mask]: a mask of
    0 writes every source index to src[0] (the caller did not ask for them), without a branch.
    """
    n = ev.shape[0]
    mtr = st[5]
    capf = np.int64(_MAX_MTRS * mtr)  # the clamp and the reciprocal of _unit (integers)
    inv = np.int64(-(-(1 << 59) // mtr))
    chunk = st[_H_CHUNK]
    fan = (2 * DL + 1) ** 2
    room = out.shape[0]
    for start in range(first, n, chunk):
        stop = min(start + chunk, n)
        if j + (stop - start) * fan > room:
            return j, start
        m = _dlayer_pass(ev, st, start, stop, capf, inv)
        j0 = j
        j = _alayer_pass(ev, st, m, out, src, src_mask, j, DL, capf, inv)
        st[_C_IN] += stop - start
        st[_C_DOUT] += m
        st[_C_OUT] += j - j0
    return j, n


@numba.njit(cache=True, **_FAST)
def _ldsi_batch(ev, first, st, out, src, src_mask, j):
    """Filter ev[first:] with the state st into out/src (see _batch); DL picks a kernel
    specialised for it."""
    dl = st[8]
    if dl == 1:
        return _batch(ev, first, st, out, src, src_mask, j, 1)
    if dl == 0:
        return _batch(ev, first, st, out, src, src_mask, j, 0)
    if dl == 2:
        return _batch(ev, first, st, out, src, src_mask, j, 2)
    return _batch(ev, first, st, out, src, src_mask, j, dl)


@numba.njit(cache=True, **_FAST)
def _small_out(ev, st):
    """A small batch (≤ _SMALL outputs even if every slot fired) with its buffers allocated
    here: one array back and nothing to allocate or slice in Python (the CN calls this once
    per 1 ms of events, so the few µs of Python per call are the cost that counts)."""
    room = ev.shape[0] * (2 * st[8] + 1) ** 2 + 16
    out = np.empty(room, dtype=ev.dtype)
    src = np.empty(1, dtype=np.int64)
    zero = np.int64(0)  # not a literal 0: one compiled kernel for both paths
    j, _ = _ldsi_batch(ev, zero, st, out, src, _NONE, zero)
    return out[:j]


@numba.njit(cache=True, **_FAST)
def _small_both(ev, st):
    """_small_out with the source indices."""
    room = ev.shape[0] * (2 * st[8] + 1) ** 2 + 16
    out = np.empty(room, dtype=ev.dtype)
    src = np.empty(room, dtype=np.int64)
    zero = np.int64(0)
    j, _ = _ldsi_batch(ev, zero, st, out, src, _ALL, zero)
    return out[:j], src[:j]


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
        self._params = new
        self._fan = (2 * new.DL + 1) ** 2
        return new

    def reset(self) -> None:
        """Forget all potentials, timestamps and counters (as after power-up)."""
        self._state[_C0:_C0 + 8] = 0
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
        return ((st[d:d + self._plane] >> 4).reshape(shape),
                (st[a:a + self._plane] >> 4).reshape(shape))

    @property
    def stats(self) -> LdsiStats:
        c = self._state[_C0:_C0 + 6].tolist()
        return LdsiStats(*c)

    def process(self, events: np.ndarray) -> np.ndarray:
        """Filter one batch; returns the Player events (EVENT_DTYPE)."""
        if type(events) is not np.ndarray or events.dtype is not self._dtype_ok \
                or not events.flags.c_contiguous:
            events = self._checked(events)
        if events.shape[0] * self._fan <= _SMALL:
            return _small_out(events, self._state)
        return self._run(events, False)[0]

    def process_with_source(self, events: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Filter one batch; also return, per output, the index of the input that caused it."""
        if type(events) is not np.ndarray or events.dtype is not self._dtype_ok \
                or not events.flags.c_contiguous:
            events = self._checked(events)
        if events.shape[0] * self._fan <= _SMALL:
            return _small_both(events, self._state)
        return self._run(events, True)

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
        out = np.empty(room, EVENT_DTYPE)
        src = np.empty(room if with_source else 1, np.int64)
        mask = _ALL if with_source else _NONE
        j, done = _ldsi_batch(events, 0, st, out, src, mask, 0)
        while done < n:
            room = 2 * room + min(n, _CHUNK) * fan
            grown = np.empty(room, EVENT_DTYPE)
            grown[:j] = out[:j]
            out = grown
            if with_source:
                grown_src = np.empty(room, np.int64)
                grown_src[:j] = src[:j]
                src = grown_src
            j, done = _ldsi_batch(events, done, st, out, src, mask, j)
        if n >= _CHUNK:  # learn the output rate from big batches only (cheap to get wrong)
            self._rate = 1.25 * j / n
        return out[:j], src[:j]


def warm_up() -> None:
    """Compile (or load from cache) the kernels now, so the first real batch is not late."""
    f = Ldsi(width=8, height=8)
    ev = np.zeros(4, dtype=EVENT_DTYPE)
    ev["x"] = 3
    ev["y"] = 3
    ev["t"] = np.arange(4)
    f.process(ev)  # the small-batch paths
    f.process_with_source(ev)
    f._run(ev, False)  # the large-batch path
