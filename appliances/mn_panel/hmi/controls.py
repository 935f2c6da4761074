"""What the operator may change on the HMI, checked, applied and logged.

Each change is one named knob with its value; it goes where the cell keeps it, through the
panel's API for changes (PanelApp.set_command, set_ldsi_preset, set_vision_parameters):

* ``source`` (event/frame/manual/home), ``manual_x`` / ``manual_y`` (mm), ``path`` (0..3),
  ``speed`` (0..2 or low/medium/high), ``light`` (0/1), ``reset_ack`` (1), ``motion``
  (cyclic/profile: how the drive follows, docs/DESIGN.md "Motion"): the panel's own
  command record 0x2000 (the control loop reads it every cycle; the limits of the dictionary
  refuse a bad value, as for an SDO write);
* ``ldsi_preset`` (0..2 or low/medium/high): LDSI_Preset_U8 on the camera CN, by SDO through
  the MN's SDO client, waited for (≤ SDO_TIMEOUT_S): the answer says whether the CN took it;
* ``vision`` ({name: value}): the vision PC's detector parameters, the Modbus server's register
  image (``set_parameters``, validated like a Modbus write).

Every accepted change is logged at INFO with its value, every refused one at WARNING with why.
Runs in an executor thread of the HMI server (an SDO transfer blocks for a few cycles), never in
the cycle.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Callable

from appliances.mn_panel.app import NotStarted, PanelApp
from appliances.mn_panel.objects import Motion, Source
from epl.sdo.errors import SdoAbortError

log = logging.getLogger("mn_panel.hmi")
SDO_TIMEOUT_S = 5.0
LEVELS = ("low", "medium", "high")


class ChangeError(ValueError):
    """A change the HMI refuses (bad name or value, or the target refused it)."""


def _level(value: Any, what: str) -> int:
    if isinstance(value, str) and value.lower() in LEVELS:
        return LEVELS.index(value.lower())
    return _int(value, what, 0, 2)


def _int(value: Any, what: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise ChangeError(f"{what}: {value!r} is not a number")
    try:
        f = float(value)
    except ValueError:
        raise ChangeError(f"{what}: {value!r} is not a number") from None
    if not f.is_integer() or not lo <= f <= hi:
        raise ChangeError(f"{what}: {value!r} is not an integer in {lo}..{hi}")
    return int(f)


def _member(enum: Any, value: Any, what: str) -> Any:
    """An enum member by its name (any case) or its value."""
    try:
        return enum[str(value).upper()] if isinstance(value, str) else enum(value)
    except (KeyError, ValueError):
        raise ChangeError(f"{what}: {value!r}; one of "
                          + ", ".join(m.name.lower() for m in enum)) from None


def _mm(value: Any, what: str) -> int:
    try:
        f = float(value)
    except (TypeError, ValueError):
        raise ChangeError(f"{what}: {value!r} is not a length in mm") from None
    if f != f or abs(f) > 10_000:
        raise ChangeError(f"{what}: {value!r} mm is out of range")
    return round(f * 1000)  # µm, the object's unit


@dataclass
class Controls:
    app: PanelApp
    #: called with each accepted change record (the state builder keeps the last few)
    record: Callable[[dict[str, Any]], None] | None = None

    def _od(self, name: str, value: int) -> None:
        try:
            self.app.set_command(name, value)
        except NotStarted as exc:
            raise ChangeError(str(exc)) from None
        except (SdoAbortError, ValueError, TypeError) as exc:
            raise ChangeError(f"{name}: {exc}") from None

    def _sdo_preset(self, preset: int) -> None:
        try:
            self.app.set_ldsi_preset(preset, SDO_TIMEOUT_S)
        except NotStarted as exc:
            raise ChangeError(str(exc)) from None
        except SdoAbortError as exc:
            raise ChangeError(f"ldsi_preset: the camera refused it: {exc}") from None
        except TimeoutError:
            raise ChangeError(f"ldsi_preset: no SDO answer from the camera in {SDO_TIMEOUT_S} s") \
                from None
        except Exception as exc:
            raise ChangeError(f"ldsi_preset: {type(exc).__name__}: {exc}") from None

    def apply_one(self, name: str, value: Any) -> Any:
        """Apply one change; returns the value as stored. ChangeError if refused."""
        if name == "source":
            src = _member(Source, value, name)
            self._od("Source_U8", int(src))
            return src.name.lower()
        if name == "motion":
            m = _member(Motion, value, name)
            self._od("MotionMode_U8", int(m))
            return m.name.lower()
        if name in ("manual_x", "manual_y"):
            um = _mm(value, name)
            self._od("ManualX_I32" if name == "manual_x" else "ManualY_I32", um)
            return um / 1000
        if name == "path":
            p = _int(value, name, 0, 3)
            self._od("Path_U8", p)
            return p
        if name == "speed":
            s = _level(value, name)
            self._od("Speed_U8", s)
            return s
        if name == "light":
            lv = _int(value, name, 0, 1)
            self._od("Light_U8", lv)
            return lv
        if name == "reset_ack":
            if _int(value, name, 1, 1) != 1:
                raise ChangeError("reset_ack: write 1")
            self._od("ResetAck_U8", 1)
            return 1
        if name == "ldsi_preset":
            p = _level(value, name)
            self._sdo_preset(p)
            return p
        if name == "vision":
            if not isinstance(value, dict) or not value:
                raise ChangeError("vision: give {parameter: value, ...}")
            try:
                ints = {str(k): _int(v, f"vision.{k}", 0, 0xFFFF) for k, v in value.items()}
                return self.app.set_vision_parameters(**ints)
            except NotStarted as exc:
                raise ChangeError(f"vision: {exc}") from None
            except ValueError as exc:
                raise ChangeError(str(exc)) from None
        raise ChangeError(f"unknown setting {name!r}; known: source, manual_x, manual_y, path, "
                          "speed, light, reset_ack, motion, ldsi_preset, vision")

    def apply(self, changes: dict[str, Any], who: str) -> dict[str, Any]:
        """Apply each change in order; stops at the first refusal (ChangeError, logged)."""
        if not isinstance(changes, dict) or not changes:
            raise ChangeError("give a JSON object {setting: value, ...}")
        done: dict[str, Any] = {}
        for name, value in changes.items():
            try:
                stored = self.apply_one(str(name), value)
            except ChangeError as exc:
                log.warning("HMI change refused (%s): %s = %r: %s", who, name, value, exc)
                raise ChangeError(f"{exc} (applied before it: {list(done) or 'nothing'})") \
                    from None
            done[name] = stored
            log.info("HMI change (%s): %s = %r", who, name, stored)
            if self.record is not None:
                self.record({"t": time.strftime("%H:%M:%S"), "name": name, "value": stored})
        return done
