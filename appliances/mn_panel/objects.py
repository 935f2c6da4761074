"""The panel's own objects in the MN's dictionary (0x2000..0x20FF), declared once.

The HMI and ``eplcell sdo write 240 INDEX SUB VALUE`` (node 240 = the MN's own dictionary,
through the control socket) steer the cell through 0x2000; 0x2001 shows the kinematics the IK
runs on (read-only: the geometry is configuration, not a live knob); 0x2002 is the status the
control loop reports every cycle (read-only). Lengths are µm in INTEGER32 (exact, no float
rounding on the bus), times µs, stamps CLOCK_REALTIME ns.

    0x2000 Panel_Command_REC (rw)           0x2002 Panel_Status_REC (ro)
      1 Source_U8    0 event 1 frame          1 ActiveSource_U8
                     2 manual 3 home          2 TargetX_I32 / 3 TargetY_I32   µm, table
      2 ManualX_I32 / 3 ManualY_I32  µm       4 TargetAxis1_I32 / 5 ..2_I32   drive units µrad
      4 Path_U8      0 stop, 1..3             6 SensorStamp_U64   of the data used
      5 Speed_U8     0 low 1 medium 2 high    7 LastError_U8      PanelError
      6 Light_U8     0 off 1 on               8 OutOfWorkspace_U32 refused targets
      7 MaxAgeEvent_U32 µs                    9 StaleCycles_U32   cycles held on stale data
      8 MaxAgeFrame_U32 µs                   10 SamplesUsed_U32
      9 ResetAck_U8  write 1: forwarded      11..13 LatencyP50/P99/Max_U32  µs, stamp -> PReq
                     to cn_io as a pulse     14/15 DriveState1/2_U8  CiA 402 State
     10 DriveEnable_U8 1: enable sequence    16 SafetyState_U8   from cn_io
     11 FaultReset_U8  1: reset drive faults 17 Inputs_U8        from cn_io
                        automatically        18 DriveHomed_U8    bit n = axis n+1 homed
     12 MotionMode_U8  0 profile position:   19 FaultResets_U32
                       a PP target per sample
                       1 cyclic: CSP set
                       positions (motion.py)
    0x2001 Panel_Geometry_REC (ro, REAL32 mm)
      1 D 2 L1 3 L2 4 Motor1X 5 Motor1Y 6 SingularMarginDeg
"""
from __future__ import annotations

import math
from enum import IntEnum

from appliances.common.fivebar import FiveBarGeometry
from epl.od import Access, DataType as T, Entry, Var, record

RW, RO = Access.RW, Access.RO


class Source(IntEnum):
    """Where the robot's target comes from (Source_U8; CLI --source)."""

    EVENT = 0
    FRAME = 1
    MANUAL = 2
    HOME = 3


class Motion(IntEnum):
    """How the drive follows the targets (MotionMode_U8; CLI --motion)."""

    PROFILE = 0  # each sample a profile position target (0x6060 = 1): braked to a stop on it
    CYCLIC = 1  # a set position every cycle (0x6060 = 8) from the panel's set-point generator


class PanelError(IntEnum):
    """LastError_U8: the latest reason the loop held its target (0: none since start)."""

    NONE = 0
    STALE = 1  # the selected source's data is older than its max age
    NO_DATA = 2  # the source has given nothing usable yet (no valid sample, no frame result)
    OUT_OF_WORKSPACE = 3  # the IK refused the point: target held, never sent
    DRIVE_FAULT = 4  # an axis reported FAULT


COMMAND, GEOMETRY, STATUS = 0x2000, 0x2001, 0x2002
#: default max age of a sample: the event camera re-stamps with every winning event (the ball
#: moving gives hundreds per second); the frame path runs at 64 fps plus the PC's pipeline
MAX_AGE_EVENT_US = 50_000
MAX_AGE_FRAME_US = 100_000
UM_LIMIT = 10_000_000  # ±10 m: a typo, not a target


def command_entry(source: Source = Source.EVENT, path: int = 1, speed: int = 1,
                  light: int = 1, motion: Motion = Motion.CYCLIC) -> Entry:
    return record(COMMAND, "Panel_Command_REC", [
        Var(1, "Source_U8", T.UNSIGNED8, RW, int(source), 0, max(Source)),
        Var(2, "ManualX_I32", T.INTEGER32, RW, 200_000, -UM_LIMIT, UM_LIMIT),
        Var(3, "ManualY_I32", T.INTEGER32, RW, 150_000, -UM_LIMIT, UM_LIMIT),
        Var(4, "Path_U8", T.UNSIGNED8, RW, path, 0, 3),
        Var(5, "Speed_U8", T.UNSIGNED8, RW, speed, 0, 2),
        Var(6, "Light_U8", T.UNSIGNED8, RW, light, 0, 1),
        Var(7, "MaxAgeEvent_U32", T.UNSIGNED32, RW, MAX_AGE_EVENT_US, 1),
        Var(8, "MaxAgeFrame_U32", T.UNSIGNED32, RW, MAX_AGE_FRAME_US, 1),
        Var(9, "ResetAck_U8", T.UNSIGNED8, RW, 0, 0, 1),
        Var(10, "DriveEnable_U8", T.UNSIGNED8, RW, 1, 0, 1),
        Var(11, "FaultReset_U8", T.UNSIGNED8, RW, 1, 0, 1),
        Var(12, "MotionMode_U8", T.UNSIGNED8, RW, int(motion), 0, max(Motion)),
    ])


def geometry_entry(g: FiveBarGeometry) -> Entry:
    vals = (("D_R32", g.D), ("L1_R32", g.L1), ("L2_R32", g.L2), ("Motor1X_R32", g.motor1_table_x),
            ("Motor1Y_R32", g.motor1_table_y),
            ("SingularMarginDeg_R32", math.degrees(g.singular_margin_rad)))
    return record(GEOMETRY, "Panel_Geometry_REC",
                  [Var(i, n, T.REAL32, RO, float(v)) for i, (n, v) in enumerate(vals, 1)])


_STATUS = (("ActiveSource_U8", T.UNSIGNED8), ("TargetX_I32", T.INTEGER32),
           ("TargetY_I32", T.INTEGER32), ("TargetAxis1_I32", T.INTEGER32),
           ("TargetAxis2_I32", T.INTEGER32), ("SensorStamp_U64", T.UNSIGNED64),
           ("LastError_U8", T.UNSIGNED8), ("OutOfWorkspace_U32", T.UNSIGNED32),
           ("StaleCycles_U32", T.UNSIGNED32), ("SamplesUsed_U32", T.UNSIGNED32),
           ("LatencyP50_U32", T.UNSIGNED32), ("LatencyP99_U32", T.UNSIGNED32),
           ("LatencyMax_U32", T.UNSIGNED32), ("DriveState1_U8", T.UNSIGNED8),
           ("DriveState2_U8", T.UNSIGNED8), ("SafetyState_U8", T.UNSIGNED8),
           ("Inputs_U8", T.UNSIGNED8), ("DriveHomed_U8", T.UNSIGNED8),
           ("FaultResets_U32", T.UNSIGNED32))
#: status member name -> sub-index
STATUS_SUB: dict[str, int] = {n: i for i, (n, _) in enumerate(_STATUS, 1)}


def status_entry() -> Entry:
    return record(STATUS, "Panel_Status_REC",
                  [Var(i, n, t, RO, 0) for i, (n, t) in enumerate(_STATUS, 1)])


def panel_entries(g: FiveBarGeometry, **command_defaults: int) -> list[Entry]:
    return [command_entry(**command_defaults), geometry_entry(g), status_entry()]


#: command member name -> sub-index
COMMAND_SUB: dict[str, int] = {v.name: v.sub for v in command_entry().subs if v.sub}
COMMAND_NAMES: tuple[str, ...] = tuple(COMMAND_SUB)


def cmd_key(name: str) -> tuple[int, int]:
    return (COMMAND, COMMAND_SUB[name])


def status_key(name: str) -> tuple[int, int]:
    return (STATUS, STATUS_SUB[name])
