"""The camera CN's process data (PReq / PRes), declared once for both ends (epl.pdo_layout).

RPDO — in the PReq from the MN, record 0x2000 Cam_Control_REC (MN mirror 0x2100)::

    sub  name               type        meaning
    1    Enable_U8          UNSIGNED8   1: filter and track (default); 0: events are counted in
                                        and dropped, BallValid_U8 = 0
    2    ResetRequest_U8    UNSIGNED8   any CHANGE of the value resets LDSI potentials, the
                                        tracker window and the position (a toggle/counter, so a
                                        lost PReq neither loses nor repeats a reset)

TPDO — in the camera's PRes, record 0x2001 Cam_Ball_REC (MN mirror 0x2101), payload order::

    octet sub name              type        meaning
    0     1   BallStamp_U64     UNSIGNED64  CLOCK_REALTIME ns of the winning event (events carry
                                            µs: stamp = t_us · 1000); 0 before the first position
    8     2   BallX_I32         INTEGER32   ball x (column) in 1/16 px: x_px = value / BALL_SCALE
    12    3   BallY_I32         INTEGER32   ball y (row) in 1/16 px, pixel centres at integers
                                            (geometry.EVENT_CAMERA's convention, origin top-left)
    16    4   EventsIn_U32      UNSIGNED32  events received since start (wraps at 2^32)
    20    5   EventsOut_U32     UNSIGNED32  LDSI Player events since start (wraps at 2^32)
    24    6   BallValid_U8      UNSIGNED8   1: x, y come from a winning event younger than
                                            Ball_ValidTimeout_U32 (0x2022) and the camera is on

25 octets. The counters never reset (the MN gets rates by differencing consecutive PRes).
X/Y keep the last position when BallValid_U8 drops. The parameters (0x2010..0x2022) and the
status record (0x2030) are in :mod:`appliances.cn_camera.params`; they are not mapped.

:func:`object_dictionary` builds the camera's whole dictionary, the one way
(appliances.common.cn_dictionary): for the CN itself, the panel's view of it and eplcell sdo/xdd.
"""
from __future__ import annotations

from appliances.cn_camera import params
from appliances.common.cn_dictionary import cn_object_dictionary
from epl.constants import NODE_CAMERA
from epl.od import DataType as T, ObjectDictionary
from epl.pdo_layout import CnPdoLayout, PdoVar

#: where the panel mirrors this CN's process data in the MN's dictionary (docs/DESIGN.md,
#: "Process data")
MN_BASE = 0x2100
CONTROL_INDEX = 0x2000
BALL_INDEX = 0x2001
#: fixed point of BallX_I32 / BallY_I32: LSBs per pixel (1/16 px resolution)
BALL_SCALE = 16

ENABLE = PdoVar(CONTROL_INDEX, 1, "Enable_U8", T.UNSIGNED8, 1, 0, 1,
                "1: filter and track; 0: drop events, position invalid")
RESET = PdoVar(CONTROL_INDEX, 2, "ResetRequest_U8", T.UNSIGNED8, 0,
               doc="a change of value resets filter, tracker and position")
STAMP = PdoVar(BALL_INDEX, 1, "BallStamp_U64", T.UNSIGNED64,
               doc="CLOCK_REALTIME ns of the winning event")
BALL_X = PdoVar(BALL_INDEX, 2, "BallX_I32", T.INTEGER32, doc="1/16 px")
BALL_Y = PdoVar(BALL_INDEX, 3, "BallY_I32", T.INTEGER32, doc="1/16 px")
EVENTS_IN = PdoVar(BALL_INDEX, 4, "EventsIn_U32", T.UNSIGNED32, doc="events received")
EVENTS_OUT = PdoVar(BALL_INDEX, 5, "EventsOut_U32", T.UNSIGNED32, doc="LDSI output events")
VALID = PdoVar(BALL_INDEX, 6, "BallValid_U8", T.UNSIGNED8, 0, 0, 1, "position is fresh")

LAYOUT = CnPdoLayout(
    NODE_CAMERA, {CONTROL_INDEX: "Cam_Control_REC", BALL_INDEX: "Cam_Ball_REC"},
    rpdo=(ENABLE, RESET),
    tpdo=(STAMP, BALL_X, BALL_Y, EVENTS_IN, EVENTS_OUT, VALID),
    extra=tuple(params.entries()))


def object_dictionary() -> ObjectDictionary:
    """A fresh camera dictionary with the default PDO mapping written (what the CN boots with;
    appliances.common.cn_dictionary)."""
    return cn_object_dictionary(LAYOUT)
