"""What an operator does at the cell: press the buttons (on the plant's bus, as a person at the
table would) and acknowledge the safety relay on the panel after power-on."""
from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from appliances.common import bus

BUTTONS = {"estop-cabinet": bus.Button.ESTOP_CABINET, "estop-robot": bus.Button.ESTOP_ROBOT,
           "reset": bus.Button.RESET}
_FIELD = {bus.Button.ESTOP_CABINET: "estop_cabinet", bus.Button.ESTOP_ROBOT: "estop_robot",
          bus.Button.RESET: "reset"}
#: the panel's Panel_Command_REC/ResetAck_U8 (node 240): 1 is forwarded to cn_io as a reset pulse
ACK_INDEX, ACK_SUB = 0x2000, 9


def press(button: str, pressed: bool, connect: list[str], timeout: float) -> bool:
    """Publish one BUTTON_CMD until the plant's published button state shows it (True), or
    ``timeout`` s pass (False). An E-stop latches; reset is momentary (press, then release)."""
    b = BUTTONS[button]
    session = bus.open_session(listen=[], connect=connect)
    try:
        sub = bus.BusSubscriber(session, bus.Key.BUTTONS)
        pub = bus.BusPublisher(session, bus.Key.BUTTON_CMD)
        cmd = np.zeros(1, bus.BUTTON_CMD_DTYPE)
        cmd["button"], cmd["pressed"] = int(b), int(pressed)
        deadline = time.monotonic() + timeout
        sent_at = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() - sent_at > 0.5:  # resend until seen: the route may be new
                cmd["t_ns"] = time.time_ns()
                pub.put([cmd])
                sent_at = time.monotonic()
            msg = sub.recv(timeout=0.05)
            if msg is not None and int(msg["buttons"][_FIELD[b]][-1]) == int(pressed):
                return True
        return False
    finally:
        session.close()


def acknowledge_safety(statuses: Callable[[], dict[str, dict | None]],
                       relay: Callable[[], dict | None], control_socket: str,
                       stopping: Callable[[], bool], timeout_s: float = 60.0) -> bool:
    """Once the panel and the I/O node are OPERATIONAL, acknowledge the safety relay (it opens
    at power-up and needs a reset before anything moves) until the I/O node reports it closed
    (``relay()['state'] == 'RUN'``). True when it is."""
    import os

    from epl.runtime.control import request

    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not stopping():
        if (relay() or {}).get("state") == "RUN":
            return True
        st = statuses()
        ready = all((st.get(n) or {}).get("state") == "OPERATIONAL" for n in ("mn_panel", "cn_io"))
        if ready and os.path.exists(control_socket):
            try:
                request(control_socket, {"op": "sdo_write", "node": 240, "index": ACK_INDEX,
                                         "sub": ACK_SUB, "data": "01"}, timeout=5)
            except OSError:
                pass
            time.sleep(1.0)
        time.sleep(0.2)
    return False
