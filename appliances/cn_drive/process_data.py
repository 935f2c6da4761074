"""The drive CN's process data (CN 2), declared once for the CN and for the panel's mirror.

Units ("bus units" of appliances/cn_drive/drive.py): positions and following errors in µrad
(INTEGER32, 1 unit = 1e-6 rad, ±2147 rad), velocities in µrad/s, all in the drive's position
frame (the encoder reading after homing; the arm angle itself once homed with method 37 on the
parked pose, see drive.py). Stamps are CLOCK_REALTIME ns (UNSIGNED64).

PReq (MN -> drive, RPDO), 22 octets, in payload order::

    0x2000/1 ControlWord1_U16       CiA 402 controlword 0x6040, axis 1
    0x2000/2 ModesOfOperation1_I8   0x6060: 1 profile position, 6 homing (method 37),
                                    8 cyclic synchronous position
    0x2000/3 TargetPosition1_I32    0x607A, µrad
    0x2001/1..3                      the same for axis 2 (CiA 402: 0x6840, 0x6860, 0x687A)
    0x2002/1 SensorStamp_U64        time of the sensor data the targets were computed from

PRes (drive -> MN, TPDO), 43 octets::

    0x2003/1 StatusWord1_U16        0x6041 (bit 14: STO active, bit 13: following error,
                                    bit 12: set-point acknowledge / homing attained /
                                    following the target, by mode)
    0x2003/2 ModesDisplay1_I8       0x6061
    0x2003/3 PositionActual1_I32    0x6064, µrad
    0x2003/4 VelocityActual1_I32    0x606C, µrad/s
    0x2003/5 FollowingError1_I32    0x60F4, µrad (set position - actual position)
    0x2003/6 ErrorCode1_U16         0x603F (0x8611 following error)
    0x2004/1..6                      the same for axis 2 (0x6841 ...)
    0x2005/1 SensorStampEcho_U64    SensorStamp_U64 of the target being followed (0: none yet)
    0x2005/2 DriveFlags_U8          bit 0 STO active, bit 1 STO wire stale (no signal from
                                    the safety relay), bit 2 command timeout (no valid PReq)

The drive answers PReq k with the PRes built after PReq k-1 (the PRes leaves first, epl.dll.cn),
so a TPDO shows the drive's reaction to a command one cycle later.

Parameters (SDO, not mapped) at 0x2010 Drive_Parameters_REC: CommandTimeoutCycles_U16
(cycles without a valid PReq before the quick stop, drive.py), StoWireTimeoutMs_U16 (no signal
on the STO wire for this long = STO active), AnglesIdlePeriodMs_U16 (how often the arm angles
go to the plant while nothing moves; while moving: every drive cycle).
"""
from __future__ import annotations

import math

from appliances.common.cn_dictionary import cn_object_dictionary
from epl.od import Access, DataType as T, ObjectDictionary, Var, record
from epl.pdo_layout import CnPdoLayout, PdoVar

NODE_ID = 2
#: where the panel mirrors this CN's process data in the MN's dictionary (docs/DESIGN.md,
#: "Process data")
MN_BASE = 0x2200

CMD_AXIS = (0x2000, 0x2001)
CMD_DRIVE = 0x2002
STATUS_AXIS = (0x2003, 0x2004)
STATUS_DRIVE = 0x2005
PARAMS = 0x2010

#: DriveFlags_U8 bits
FLAG_STO = 1 << 0
FLAG_STO_WIRE_STALE = 1 << 1
FLAG_COMMAND_TIMEOUT = 1 << 2

I32_MIN, I32_MAX = -0x8000_0000, 0x7FFF_FFFF
#: position/velocity/following-error units on the bus: 1 unit = 1 µrad (int32: ±2147 rad)
UNITS_PER_RAD = 1_000_000
#: the axes' default motion limits, which the MN's set-point generator keeps within: profile
#: acceleration/deceleration (0x6083/0x6084, rad/s²) and the arm speed limit, 3000 rpm through
#: the 10:1 gearbox (rad/s)
PROFILE_ACCELERATION_RAD_S2 = 200.0
MOTOR_RPM, GEAR_RATIO = 3000.0, 10.0
ARM_SPEED_LIMIT_RAD_S = MOTOR_RPM * 2.0 * math.pi / 60.0 / GEAR_RATIO


def to_units(rad: float) -> int:
    """Radians -> int32 bus units, saturating at the int32 range."""
    u = round(rad * UNITS_PER_RAD)
    return I32_MIN if u < I32_MIN else I32_MAX if u > I32_MAX else u


def from_units(units: int) -> float:
    """Int32 bus units -> radians."""
    return units / UNITS_PER_RAD


def _axis_cmd(i: int) -> tuple[PdoVar, ...]:
    n, idx = i + 1, CMD_AXIS[i]
    return (PdoVar(idx, 1, f"ControlWord{n}_U16", T.UNSIGNED16, doc="CiA 402 0x6040"),
            PdoVar(idx, 2, f"ModesOfOperation{n}_I8", T.INTEGER8, 1, doc="0x6060: 1 PP, 6 homing, 8 CSP"),
            PdoVar(idx, 3, f"TargetPosition{n}_I32", T.INTEGER32, doc="0x607A, µrad"))


def _axis_status(i: int) -> tuple[PdoVar, ...]:
    n, idx = i + 1, STATUS_AXIS[i]
    return (PdoVar(idx, 1, f"StatusWord{n}_U16", T.UNSIGNED16, doc="0x6041"),
            PdoVar(idx, 2, f"ModesDisplay{n}_I8", T.INTEGER8, 1, doc="0x6061"),
            PdoVar(idx, 3, f"PositionActual{n}_I32", T.INTEGER32, doc="0x6064, µrad"),
            PdoVar(idx, 4, f"VelocityActual{n}_I32", T.INTEGER32, doc="0x606C, µrad/s"),
            PdoVar(idx, 5, f"FollowingError{n}_I32", T.INTEGER32, doc="0x60F4, µrad"),
            PdoVar(idx, 6, f"ErrorCode{n}_U16", T.UNSIGNED16, doc="0x603F"))


RW = Access.RW
COMMAND_TIMEOUT_CYCLES = 10
PARAMETERS = record(PARAMS, "Drive_Parameters_REC", [
    # 10 cycles (20 ms at the whole cell's 2 ms): with 3, this host's 5-10 ms stalls made the
    # drive quick-stop several times a minute in the whole cell, each costing the robot ~10
    # cycles of re-enable while the ball ran on; the E-stop path (STO wire) is not affected
    Var(1, "CommandTimeoutCycles_U16", T.UNSIGNED16, RW, COMMAND_TIMEOUT_CYCLES, 1, 1000),
    Var(2, "StoWireTimeoutMs_U16", T.UNSIGNED16, RW, 100, 5, 2000),
    Var(3, "AnglesIdlePeriodMs_U16", T.UNSIGNED16, RW, 100, 1, 10_000),
])

LAYOUT = CnPdoLayout(
    NODE_ID,
    {CMD_AXIS[0]: "Axis1_Command_REC", CMD_AXIS[1]: "Axis2_Command_REC",
     CMD_DRIVE: "Drive_Command_REC", STATUS_AXIS[0]: "Axis1_Status_REC",
     STATUS_AXIS[1]: "Axis2_Status_REC", STATUS_DRIVE: "Drive_Status_REC"},
    rpdo=(*_axis_cmd(0), *_axis_cmd(1),
          PdoVar(CMD_DRIVE, 1, "SensorStamp_U64", T.UNSIGNED64, doc="CLOCK_REALTIME ns")),
    tpdo=(*_axis_status(0), *_axis_status(1),
          PdoVar(STATUS_DRIVE, 1, "SensorStampEcho_U64", T.UNSIGNED64, doc="CLOCK_REALTIME ns"),
          PdoVar(STATUS_DRIVE, 2, "DriveFlags_U8", T.UNSIGNED8, doc="STO / stale wire / timeout")),
    extra=(PARAMETERS,),
)


def object_dictionary() -> ObjectDictionary:
    """A fresh drive dictionary with the default PDO mapping written (what the CN boots with;
    appliances.common.cn_dictionary)."""
    return cn_object_dictionary(LAYOUT)


class DriveMirror:
    """The panel's view of the drive: the MN's mirror objects, by name, on the cyclic path.

    Reads and writes go straight to the MN dictionary's process image (``od.values``), as the
    PDO plans do, so it costs a dict access per value; use it in MnDevice.on_process_data.
    """

    def __init__(self, od: object, mn_base: int = MN_BASE) -> None:
        self.values = od.values  # type: ignore[attr-defined]
        k = lambda name: LAYOUT.mn_key(mn_base, LAYOUT.var(name))  # noqa: E731
        self._cw = (k("ControlWord1_U16"), k("ControlWord2_U16"))
        self._mode = (k("ModesOfOperation1_I8"), k("ModesOfOperation2_I8"))
        self._target = (k("TargetPosition1_I32"), k("TargetPosition2_I32"))
        self._stamp = k("SensorStamp_U64")
        self._sw = (k("StatusWord1_U16"), k("StatusWord2_U16"))
        self._pos = (k("PositionActual1_I32"), k("PositionActual2_I32"))
        self._vel = (k("VelocityActual1_I32"), k("VelocityActual2_I32"))
        self._ferr = (k("FollowingError1_I32"), k("FollowingError2_I32"))
        self._echo = k("SensorStampEcho_U64")
        self._flags = k("DriveFlags_U8")

    def command(self, axis: int, controlword: int, target_units: int | None = None,
                mode: int | None = None) -> None:
        v = self.values
        v[self._cw[axis]] = controlword & 0xFFFF
        if target_units is not None:
            v[self._target[axis]] = max(I32_MIN, min(I32_MAX, int(target_units)))
        if mode is not None:
            v[self._mode[axis]] = mode

    def set_stamp(self, stamp_ns: int) -> None:
        self.values[self._stamp] = stamp_ns

    def statusword(self, axis: int) -> int:
        return self.values[self._sw[axis]]

    def position(self, axis: int) -> int:
        return self.values[self._pos[axis]]

    def velocity(self, axis: int) -> int:
        return self.values[self._vel[axis]]

    def following_error(self, axis: int) -> int:
        return self.values[self._ferr[axis]]

    @property
    def stamp_echo(self) -> int:
        return self.values[self._echo]

    @property
    def flags(self) -> int:
        return self.values[self._flags]
