"""The MN's control socket: how `eplcell sdo` reaches a running cell.

A UNIX stream socket in the run folder (it works across network namespaces, being a file),
one JSON object per line each way. The server runs in its own thread and never touches the
cycle: SDO requests go to the thread-safe SDO client, whose frames leave through the MN's
asynchronous slot like any other.

Requests: ``{"op": "sdo_read", "node": 1, "index": 4102, "sub": 0}`` → ``{"ok": true,
"data": "<hex>"}``; ``{"op": "sdo_write", ..., "data": "<hex>"}`` → ``{"ok": true}``; errors
→ ``{"ok": false, "error": "...", "abort_code": 0x06020000}`` (abort_code only for an abort).
Node 240 addresses the MN's own dictionary.
"""
from __future__ import annotations

import json
import logging
import os
import socket
import threading
from typing import Any

from epl.device import MnDevice
from epl.sdo.errors import SdoAbortError, SdoConnectionClosed

log = logging.getLogger("epl.runtime.control")
SDO_TIMEOUT_S = 5.0
#: a transfer cut by a CN reboot (connection closed) is tried again this often in all
SDO_ATTEMPTS = 3


class ControlServer(threading.Thread):
    def __init__(self, path: str, binding: MnDevice) -> None:
        super().__init__(daemon=True, name="control")
        self.path, self.binding = path, binding
        if os.path.exists(path):
            os.unlink(path)
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.bind(path)
        self._sock.listen(8)
        self._halt = threading.Event()

    def run(self) -> None:
        self._sock.settimeout(0.2)
        while not self._halt.is_set():
            try:
                conn, _ = self._sock.accept()
            except (socket.timeout, OSError):
                continue
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        with conn, conn.makefile("rw") as f:
            for line in f:
                try:
                    reply = self._handle(json.loads(line))
                except Exception as exc:  # a bad request is answered, never fatal
                    reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
                f.write(json.dumps(reply) + "\n")
                f.flush()

    def _handle(self, req: dict[str, Any]) -> dict[str, Any]:
        op = req.get("op")
        b = self.binding
        if op == "status":
            return {"ok": True, "state": b.mn.state.name}
        if op not in ("sdo_read", "sdo_write"):
            return {"ok": False, "error": f"unknown op {op!r}"}
        node, index, sub = int(req["node"]), int(req["index"]), int(req["sub"])
        try:
            if node == b.mn.node_id:
                if op == "sdo_read":
                    return {"ok": True, "data": b.od.read_bytes(index, sub).hex()}
                b.od.write_bytes(index, sub, bytes.fromhex(req["data"]))
                return {"ok": True}
            if node not in b.mn.cns:
                return {"ok": False, "error": f"node {node} is not a CN of this MN"}
            for attempt in range(SDO_ATTEMPTS):
                try:
                    if op == "sdo_read":
                        data = b.sdo.read(node, index, sub).result(SDO_TIMEOUT_S)
                        return {"ok": True, "data": data.hex()}
                    b.sdo.write(node, index, sub, bytes.fromhex(req["data"])).result(
                        SDO_TIMEOUT_S)
                    return {"ok": True}
                except SdoConnectionClosed:
                    # the CN was dropped or rebooted under the transfer: a new connection
                    # is set up by the next attempt
                    if attempt == SDO_ATTEMPTS - 1:
                        raise
                    log.info("SDO to node %d: connection closed, retrying", node)
            raise AssertionError("unreachable")
        except SdoAbortError as exc:
            return {"ok": False, "error": str(exc), "abort_code": int(exc.code)}
        except TimeoutError:
            return {"ok": False, "error": f"no SDO answer from node {node} in {SDO_TIMEOUT_S} s"}
        except Exception as exc:
            return {"ok": False, "error": f"{type(exc).__name__}: {exc}"}

    def stop(self) -> None:
        self._halt.set()
        self._sock.close()
        try:
            os.unlink(self.path)
        except OSError:
            pass


def request(path: str, req: dict[str, Any],
            timeout: float = SDO_ATTEMPTS * SDO_TIMEOUT_S + 2) -> dict:
    """Send one request to a running MN and return its reply."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        s.connect(path)
        s.sendall((json.dumps(req) + "\n").encode())
        buf = b""
        while not buf.endswith(b"\n"):
            chunk = s.recv(65536)
            if not chunk:
                break
            buf += chunk
    return json.loads(buf)
