"""The camera's parameters as object-dictionary entries, so the MN sets them by SDO while running.

One VAR per parameter (sub-index 0), so ``eplcell sdo write 1 0x2014 0 9`` sets TNE; each
entry's lowLimit/highLimit come from the parameter dataclasses' own limits (LDSI_LIMITS,
TRACKER_LIMITS), so the dictionary refuses an out-of-range write with the DS 301 abort code
(VALUE_TOO_HIGH / VALUE_TOO_LOW) before any application code sees it.

    0x2010  LDSI_Preset_U8          0 low, 1 medium, 2 high: writing it writes all of 0x2011..19
    0x2011  LDSI_ERCO_U8 .. 0x2019 LDSI_DL_U8   one per LDSI parameter, order of LDSI_ORDER
            (LDSI_MTR_U32 in µs)
    0x2020  Tracker_Window_U8       filtered events per position estimate
    0x2021  Tracker_Radius_U8       neighbourhood counted around each event, px (Chebyshev)
    0x2022  Ball_ValidTimeout_U32   µs: BallValid_U8 drops when the winning event is older
    0x2023  Tracker_MinNeighbours_U8  fewest neighbours of a winner that makes a position
    0x2024  Tracker_Centroid_U8     px: position = mean of the window's events this near the winner
    0x2025  HotPixel_LearnMs_U16    ms the mask learns after start (a write learns again)
    0x2026  HotPixel_MinHz_U16      Hz: a pixel firing this often while learning is masked
    0x2027  Tracker_Mode_U8         0: the paper's consecutive windows; 1: fresh events (default)
    0x2028  Tracker_MaxAge_U32      µs, fresh mode: events this much older than the newest leave
    0x2029  Tracker_Recency_U32     µs, fresh mode: an event's weight is exp(−age / this)
    0x202A  Tracker_BallRadius16_U8 1/16 px, fresh mode: radius of the circle fitted (0: none)
    0x202B  Tracker_MaxSpeed_U16    px/s, fresh mode: an estimate farther than this speed allows
            is not taken (0: no limit)
    0x202C  Tracker_RawMinNeighbours_U8  fresh mode: once LDSI passes none of a slowing ball's
            events, estimates from the unfiltered events near it, with this gate (0: off)
    0x2030  Cam_Status_REC (ro)     bus and filter counters, for SDO reads and the HMI

Reading LDSI_Preset_U8 gives the preset last written; single-parameter writes after it make a
custom set that no preset number names (the individual entries always tell the truth).
"""
from __future__ import annotations

from types import MappingProxyType
from typing import Mapping

from appliances.cn_camera.ldsi import LDSI_LIMITS, LdsiParams, ParamLimit
from appliances.cn_camera.presets import DEFAULT_PRESET, PRESETS
from appliances.cn_camera.tracker import TRACKER_LIMITS, TrackerParams
from epl.od import Access, DataType as T, Entry, ObjectDictionary, Var, record, var

PRESET_INDEX = 0x2010
#: preset number (the value of LDSI_Preset_U8) -> preset name, the product's three levels
PRESET_NAMES: tuple[str, ...] = ("low", "medium", "high")
#: LDSI parameters in index order from 0x2011 (fixed: the panel and XDD rely on it)
LDSI_ORDER: tuple[str, ...] = ("ERCO", "ERCN", "ERNC", "TCE", "TNE", "MTR", "DERP", "DERC", "DL")
LDSI_INDEX: Mapping[str, int] = MappingProxyType(
    {name: PRESET_INDEX + 1 + i for i, name in enumerate(LDSI_ORDER)})
TRACKER_INDEX: Mapping[str, int] = MappingProxyType(
    {"window": 0x2020, "radius": 0x2021, "min_neighbours": 0x2023, "centroid": 0x2024,
     "mode": 0x2027, "max_age_us": 0x2028, "recency_us": 0x2029, "ball_radius16": 0x202A,
     "max_speed_px_s": 0x202B, "raw_min_neighbours": 0x202C})
TRACKER_NAMES: Mapping[str, str] = MappingProxyType(
    {"window": "Window", "radius": "Radius", "min_neighbours": "MinNeighbours",
     "centroid": "Centroid", "mode": "Mode", "max_age_us": "MaxAge", "recency_us": "Recency",
     "ball_radius16": "BallRadius16", "max_speed_px_s": "MaxSpeed",
     "raw_min_neighbours": "RawMinNeighbours"})
#: hot-pixel mask (appliances/cn_camera/hotpixel.py): learning time and rate limit
HOT_LEARN_INDEX, HOT_MIN_HZ_INDEX = 0x2025, 0x2026
VALID_TIMEOUT_INDEX = 0x2022
#: default age limit of a valid position: 50 ms (a ball at 1.4 m/s moves ~20 px in it)
VALID_TIMEOUT_US = 50_000
#: the mask learns for 2 s and drops pixels above 10 Hz: the plant's hot pixels fire at 20-200 Hz,
#: its shot noise at 0.2-1 Hz, and a rolling ball crosses a pixel in a few ms, a few events
HOT_LEARN_MS, HOT_MIN_HZ = 2000, 10
STATUS_INDEX = 0x2030
#: Cam_Status_REC members: sub -> name (all UNSIGNED32, counting since start, wrapping)
STATUS_SUBS: Mapping[int, str] = MappingProxyType({
    1: "BusReceived_U32",  # zenoh samples of cell/plant/events decoded
    2: "BusGaps_U32",  # samples the sequence numbers say were lost on the way
    3: "BusReorders_U32",
    4: "BusRestarts_U32",  # the plant restarted (new epoch)
    5: "BusMalformed_U32",  # payloads that did not decode: counted and dropped
    6: "InboxOverflow_U32",  # samples dropped because the node thread fell behind
    7: "EventsOutside_U32",  # events with an address outside the sensor: dropped
    8: "Positions_U32",  # tracker windows completed (position estimates)
    9: "HotPixels_U32",  # pixels the hot-pixel mask drops
})
STATUS_KEYS: Mapping[str, tuple[int, int]] = MappingProxyType(
    {name: (STATUS_INDEX, sub) for sub, name in STATUS_SUBS.items()})

assert set(LDSI_ORDER) == set(LDSI_LIMITS), "LDSI_ORDER must name every LDSI parameter"
assert set(TRACKER_INDEX) == set(TRACKER_LIMITS), "TRACKER_INDEX must name every tracker parameter"
assert all(p in PRESETS for p in PRESET_NAMES)


def _type_for(lim: ParamLimit) -> T:
    """The smallest unsigned type that holds the parameter's range."""
    if lim.min < 0:
        raise ValueError(f"{lim.name}: negative limits need a signed type")
    for t, top in ((T.UNSIGNED8, 0xFF), (T.UNSIGNED16, 0xFFFF), (T.UNSIGNED32, 0xFFFF_FFFF)):
        if lim.max <= top:
            return t
    raise ValueError(f"{lim.name}: {lim.max} does not fit UNSIGNED32")


_SUFFIX = {T.UNSIGNED8: "U8", T.UNSIGNED16: "U16", T.UNSIGNED32: "U32"}


def _param_var(index: int, name: str, lim: ParamLimit, default: int) -> Entry:
    t = _type_for(lim)
    return var(index, f"{name}_{_SUFFIX[t]}", t, Access.RW, default, low=lim.min, high=lim.max)


def entries() -> list[Entry]:
    """Every parameter and status object of the camera (defaults: preset medium)."""
    medium = PRESETS[DEFAULT_PRESET]
    tracker = TrackerParams()
    out = [var(PRESET_INDEX, "LDSI_Preset_U8", T.UNSIGNED8, Access.RW,
               PRESET_NAMES.index(DEFAULT_PRESET), low=0, high=len(PRESET_NAMES) - 1)]
    out += [_param_var(LDSI_INDEX[n], f"LDSI_{n}", LDSI_LIMITS[n], getattr(medium, n))
            for n in LDSI_ORDER]
    out += [_param_var(TRACKER_INDEX[n], f"Tracker_{TRACKER_NAMES[n]}", TRACKER_LIMITS[n],
                       getattr(tracker, n)) for n in TRACKER_INDEX]
    out.append(var(HOT_LEARN_INDEX, "HotPixel_LearnMs_U16", T.UNSIGNED16, Access.RW,
                   HOT_LEARN_MS, low=0, high=60_000))
    out.append(var(HOT_MIN_HZ_INDEX, "HotPixel_MinHz_U16", T.UNSIGNED16, Access.RW,
                   HOT_MIN_HZ, low=1, high=10_000))
    out.append(var(VALID_TIMEOUT_INDEX, "Ball_ValidTimeout_U32", T.UNSIGNED32, Access.RW,
                   VALID_TIMEOUT_US, low=1, high=60_000_000))
    out.append(record(STATUS_INDEX, "Cam_Status_REC",
                      [Var(sub, name, T.UNSIGNED32, Access.RO, 0)
                       for sub, name in STATUS_SUBS.items()]))
    return out


def ldsi_params(od: ObjectDictionary) -> LdsiParams:
    """The LDSI parameters the dictionary holds now."""
    v = od.values
    return LdsiParams(**{n: int(v[(LDSI_INDEX[n], 0)]) for n in LDSI_ORDER})


def tracker_params(od: ObjectDictionary) -> TrackerParams:
    v = od.values
    return TrackerParams(**{n: int(v[(i, 0)]) for n, i in TRACKER_INDEX.items()})


def write_preset(od: ObjectDictionary, number: int) -> None:
    """Write every LDSI entry from preset ``number`` (the node's own write: hooks run)."""
    p = PRESETS[PRESET_NAMES[number]]
    for n in LDSI_ORDER:
        od.update(LDSI_INDEX[n], 0, int(getattr(p, n)))
