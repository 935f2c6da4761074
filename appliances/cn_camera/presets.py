"""The three LDSI filtering levels of the product (paper, Fig. "Low/medium/high LDSI filtering").

The paper shows the three levels but not their values; these were chosen on the plant-like scene
of appliances/cn_camera/synthetic.py (5 px ball at 200 px/s, 0.1–10 Hz/pixel noise), where they
keep roughly 69 %, 33 % and 13 % of the events at 1 Hz noise and 19 %, 7 % and 3 % at 10 Hz
(docs/bench_ldsi.md has the table):

- low: the Dlayer needs two events at a pixel within ~MTR (20 ms); Alayer is permissive
  (TNE 4: the unit's own Dlayer event (ERCN 2) and two neighbours', or four neighbours').
- medium: the same Dlayer with a 10 ms memory; Alayer needs about a full 3×3 neighbourhood's
  worth of support (TNE 8 against ERCN 2 + 8 × ERNC 1).
- high: three events at the pixel within 3 ms, TNE 10, and potentials that forget 3 per MTR.

Every preset decimates in the Dlayer (TCE > ERCO): besides being the "less data" of LDSI, it
keeps the Alayer fan-out (9 unit updates per Dlayer event) off most events, which is where the
kernel spends its time. An earlier "low" with TCE = ERCO (Dlayer as a wire) filtered less noise
at 10 Hz (kept 54 % of it) and ran at half the speed.

MTR is in the milliseconds, not the paper's "≈ 500 ms": its SCD camera and scene had far lower
event rates; with our ball (an edge crosses a pixel in ~5 ms) a 500 ms memory would integrate the
background noise (0.5 Hz × 9 pixels) up to the threshold. The paper's remark holds: a lower MTR
filters harder.
"""
from __future__ import annotations

from types import MappingProxyType
from typing import Mapping

from appliances.cn_camera.ldsi import LdsiParams

PRESETS: Mapping[str, LdsiParams] = MappingProxyType({
    "low": LdsiParams(ERCO=1, TCE=2, DERP=1, ERCN=2, ERNC=1, TNE=4, DERC=1, MTR=20_000, DL=1),
    "medium": LdsiParams(ERCO=1, TCE=2, DERP=1, ERCN=2, ERNC=1, TNE=8, DERC=1, MTR=10_000, DL=1),
    "high": LdsiParams(ERCO=1, TCE=3, DERP=3, ERCN=2, ERNC=1, TNE=10, DERC=3, MTR=3_000, DL=1),
})

DEFAULT_PRESET = "medium"

#: per-sensor preset sets, by the sensor name a recording gives (aedat.SENSORS' names). The
#: plant's presets above suit a 128×128 sensor at a few tens of k events/s; on a real VGA-class
#: sensor (iniVation DVXplorer, 320×240 in its sample, ~190 k events/s, a moving person) their
#: "high" (three events at a pixel within 3 ms) keeps 0.1 % of the events and loses the person
#: (docs/bench_ldsi.md, "Real sensor files"). The set below keeps 34 / 14 / 4 % there and the
#: tracker's position on LDSI's output stays with the one on the raw events. Chosen on one
#: 0.59 s recording: a starting point for such sensors, not a calibration.
SENSOR_PRESETS: Mapping[str, Mapping[str, LdsiParams]] = MappingProxyType({
    "plant": PRESETS,
    "dvxplorer": MappingProxyType({
        "low": PRESETS["low"],
        "medium": LdsiParams(ERCO=1, TCE=2, DERP=1, ERCN=2, ERNC=1, TNE=8, DERC=1, MTR=20_000,
                             DL=1),
        "high": LdsiParams(ERCO=1, TCE=2, DERP=1, ERCN=2, ERNC=1, TNE=10, DERC=1, MTR=10_000,
                           DL=1),
    }),
})
#: sensor names (aedat.SENSORS) that take another set than the plant's
SENSOR_PRESET_OF: Mapping[str, str] = MappingProxyType({
    "dvxplorer": "dvxplorer", "dvxplorerlite": "dvxplorer", "dvxplorer_lite": "dvxplorer",
    "davis346": "dvxplorer", "davis640": "dvxplorer"})


def presets_for(sensor: str | None) -> tuple[str, Mapping[str, LdsiParams]]:
    """(set name, presets) for a recording's sensor: its own set where one is shipped."""
    name = SENSOR_PRESET_OF.get(sensor or "", "plant")
    return name, SENSOR_PRESETS[name]


def preset(name: str) -> LdsiParams:
    """The named preset; ValueError listing the valid names otherwise."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r} (choose {', '.join(PRESETS)})") from None
