"""The I/O CN's process data (CN 3), declared once for the CN and for the panel's mirror.

The first octets of each direction are the io_image bytes (appliances/cn_io/io_image.py,
CiA 401 "write output 8-bit" 0x6200 / "read input 8-bit" 0x6000), so a reader of the PDO sees
the X20's process image as the module documents it; the program objects follow.

PReq (MN -> I/O, RPDO), 5 octets::

    0x2000/1 WriteOutput8Bit1_U8  manual valves: bit n = valve n+1 open (ORed with the path)
    0x2000/2 WriteOutput8Bit2_U8  bit 0 = table light on; bits 1..7 reserved (0)
    0x2001/1 PathSelect_U8        0 off, 1 loop, 2 line_x, 3 line_y (the paper's three paths)
    0x2001/2 PathSpeed_U8         0 low, 1 medium, 2 high
    0x2001/3 HmiControl_U8        bit 0 = safety reset acknowledge (acts on its 0 -> 1 edge)

PRes (I/O -> MN, TPDO), 17 octets::

    0x2002/1 ReadInput8Bit1_U8    io_image input byte: bit 0/1 E-stop cabinet/robot released
                                  (NC), bit 2 reset button pressed, bit 3 safety relay closed
    0x2002/2 InputStamp_U64       CLOCK_REALTIME ns of the button sample (the plant's stamp)
    0x2003/1 OutputsActual1_U8    valves as powered (after the safety relay's supply contacts)
    0x2003/2 OutputsActual2_U8    bit 0 = light as powered
    0x2003/3 PathActive_U8        the path the sequencer runs now (0 while off / comm lost)
    0x2003/4 PathSpeedActive_U8   its speed
    0x2003/5 RelayState_U8        RelayState: 0 STOPPED, 1 AWAIT_RESET, 2 RUN
    0x2003/6 SafetyTrips_U16      relay trips since power-up
    0x2003/7 IoFlags_U8           bit 0 comm timeout (outputs in their safe state), bit 1
                                  buttons stale (E-stop wiring read as open), bit 2 a PReq
                                  carried a path/speed/reserved bit out of range (ignored)

Parameters (SDO) at 0x2010 IO_Parameters_REC: CommTimeoutMs_U16 (no valid PReq for this
long: valves off, path stopped, CiA 401 error mode), ButtonsTimeoutMs_U16 (no button sample
for this long: E-stop contacts read as open, NC fail-safe), OutputsRefreshMs_U16 (outputs are
sent to the plant on every change and at least this often).
"""
from __future__ import annotations

from enum import IntEnum

from appliances.common.cn_dictionary import cn_object_dictionary
from epl.od import Access, DataType as T, ObjectDictionary, Var, record
from epl.pdo_layout import CnPdoLayout, PdoVar

NODE_ID = 3
#: where the panel mirrors this CN's process data in the MN's dictionary (docs/DESIGN.md,
#: "Process data")
MN_BASE = 0x2300

OUTPUTS, PROGRAM, INPUTS, STATE, PARAMS = 0x2000, 0x2001, 0x2002, 0x2003, 0x2010

#: PathSelect_U8 values -> appliances/cn_io/paths.py names (0 = off)
PATH_NAMES: dict[int, str] = {1: "loop", 2: "line_x", 3: "line_y"}
#: PathSpeed_U8 values -> paths.Speed values
SPEED_NAMES: dict[int, str] = {0: "low", 1: "medium", 2: "high"}



class RelayState(IntEnum):
    """RelayState_U8: the safety relay's state (safety.py), as the panel reads it."""

    STOPPED = 0  # an E-stop is pressed: enabling contacts open
    AWAIT_RESET = 1  # both E-stops released, contacts still open until a reset edge
    RUN = 2  # contacts closed: STO supply and valve supply live


HMI_RESET_BIT = 1 << 0
FLAG_COMM_TIMEOUT = 1 << 0
FLAG_BUTTONS_STALE = 1 << 1
FLAG_BAD_COMMAND = 1 << 2

RW = Access.RW
PARAMETERS = record(PARAMS, "IO_Parameters_REC", [
    Var(1, "CommTimeoutMs_U16", T.UNSIGNED16, RW, 100, 2, 10_000),
    Var(2, "ButtonsTimeoutMs_U16", T.UNSIGNED16, RW, 2000, 50, 10_000),
    Var(3, "OutputsRefreshMs_U16", T.UNSIGNED16, RW, 100, 10, 10_000),
])

LAYOUT = CnPdoLayout(
    NODE_ID,
    {OUTPUTS: "IO_Outputs_REC", PROGRAM: "IO_Program_REC", INPUTS: "IO_Inputs_REC",
     STATE: "IO_State_REC"},
    rpdo=(PdoVar(OUTPUTS, 1, "WriteOutput8Bit1_U8", T.UNSIGNED8, doc="manual valves"),
          PdoVar(OUTPUTS, 2, "WriteOutput8Bit2_U8", T.UNSIGNED8, doc="bit 0 light"),
          PdoVar(PROGRAM, 1, "PathSelect_U8", T.UNSIGNED8, doc="0 off, 1..3"),
          PdoVar(PROGRAM, 2, "PathSpeed_U8", T.UNSIGNED8, 1, doc="0 low, 1 medium, 2 high"),
          PdoVar(PROGRAM, 3, "HmiControl_U8", T.UNSIGNED8, doc="bit 0 reset acknowledge")),
    tpdo=(PdoVar(INPUTS, 1, "ReadInput8Bit1_U8", T.UNSIGNED8, doc="io_image input byte"),
          PdoVar(INPUTS, 2, "InputStamp_U64", T.UNSIGNED64, doc="CLOCK_REALTIME ns"),
          PdoVar(STATE, 1, "OutputsActual1_U8", T.UNSIGNED8, doc="valves powered"),
          PdoVar(STATE, 2, "OutputsActual2_U8", T.UNSIGNED8, doc="bit 0 light powered"),
          PdoVar(STATE, 3, "PathActive_U8", T.UNSIGNED8),
          PdoVar(STATE, 4, "PathSpeedActive_U8", T.UNSIGNED8),
          PdoVar(STATE, 5, "RelayState_U8", T.UNSIGNED8),
          PdoVar(STATE, 6, "SafetyTrips_U16", T.UNSIGNED16),
          PdoVar(STATE, 7, "IoFlags_U8", T.UNSIGNED8)),
    extra=(PARAMETERS,),
)


def object_dictionary() -> ObjectDictionary:
    """A fresh I/O node dictionary with the default PDO mapping written (what the CN boots with;
    appliances.common.cn_dictionary)."""
    return cn_object_dictionary(LAYOUT)
