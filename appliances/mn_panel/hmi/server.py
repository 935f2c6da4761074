"""The HMI's HTTP server: stdlib asyncio streams in their own thread, inside the panel process.

Routes: ``GET /`` (the page), ``GET /static/<file>``, ``GET /api/state`` (one JSON snapshot),
``GET /api/stream`` (server-sent events, a snapshot every 1/STREAM_HZ s), ``POST /api/set``
(a JSON object of changes, see controls.py). Viewing is open; ``/api/set`` needs the operator
token in the ``X-HMI-Token`` header (403 without it or with a wrong one).

Why stdlib and not a framework: the panel must not gain a dependency for four routes, and the
server must stay small enough to see that it never touches the cycle: it reads the values the
cycle keeps (state.py) and writes the OD like the control socket does. One snapshot is built
per stream tick however many browsers watch (cached for half a tick). One request per
connection (``Connection: close``), except the stream.
"""
from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
import os
import secrets
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from appliances.mn_panel.hmi.controls import ChangeError, Controls
from appliances.mn_panel.hmi.state import StateBuilder

if TYPE_CHECKING:
    from appliances.mn_panel.app import PanelApp

log = logging.getLogger("mn_panel.hmi")
STATIC = Path(__file__).with_name("static")
STREAM_HZ = 30
MAX_STREAMS = 8
MAX_HEADER = 16 * 1024
MAX_BODY = 64 * 1024
_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
          ".css": "text/css; charset=utf-8", ".png": "image/png", ".svg": "image/svg+xml"}
_REASON = {200: "OK", 400: "Bad Request", 403: "Forbidden", 404: "Not Found",
           405: "Method Not Allowed", 413: "Payload Too Large", 503: "Service Unavailable"}


def load_or_create_token(path: str | os.PathLike) -> str:
    """The operator token in ``path``; a new random one (mode 0600) if the file is absent/empty,
    so `eplcell up` and a respawned panel agree on it."""
    p = Path(path)
    try:
        tok = p.read_text().strip()
    except FileNotFoundError:
        tok = ""
    if tok:
        return tok
    tok = secrets.token_urlsafe(18)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(tok + "\n")
    return tok


def start_hmi(app: "PanelApp", host: str | None, port: int, token_file: str | None,
              unix_path: str | None = None) -> "HmiServer | None":
    """The panel's HMI on ``host:port`` (None: no TCP) and the UNIX socket ``unix_path`` in its
    own thread, changes allowed with the token in ``token_file`` (created if absent; None: view
    only). A port in use is logged, never fatal (the cell runs on without its HMI): None then.
    OSError if the token file cannot be made."""
    token = load_or_create_token(token_file) if token_file else None
    try:
        hmi = HmiServer(app, host, port, token, unix_path).start()
    except OSError as exc:
        log.warning("HMI not started on %s:%d%s: %s", host, port,
                    f" / {unix_path}" if unix_path else "", exc)
        return None
    log.info("HMI on %s (%s)", hmi.url,
             "changes need the token in " + token_file if token_file
             else "view only: no --hmi-token-file")
    return hmi


class HmiServer:
    """``start()`` binds (OSError if it cannot) and serves in a daemon thread; ``stop()``."""

    def __init__(self, app: "PanelApp", host: str | None = "127.0.0.1", port: int = 8080,
                 token: str | None = None, unix_path: str | None = None) -> None:
        # host None: no TCP listener; unix_path: a UNIX socket too (a file, so `eplcell up`
        # forwards to it from the host whatever namespace the panel is in)
        self.app, self.host, self._port, self.unix_path = app, host, port, unix_path
        self.token = token  # None: view only, every change refused
        self.state = StateBuilder(app)
        self.controls = Controls(app, record=self.state.changes.append)
        self.requests = 0
        self.refused = 0
        self.streams = 0
        self._cache: tuple[float, bytes] = (0.0, b"")
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: asyncio.AbstractServer | None = None
        self._unix: asyncio.AbstractServer | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    @property
    def port(self) -> int:
        if self._server is not None and self._server.sockets:
            return self._server.sockets[0].getsockname()[1]
        return self._port

    @property
    def url(self) -> str:
        tcp = f"http://{self.host}:{self.port}/" if self.host else ""
        return " and ".join(filter(None, (tcp, self.unix_path and f"unix:{self.unix_path}")))

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self, timeout: float = 5.0) -> "HmiServer":
        self._thread = threading.Thread(target=self._run, daemon=True, name="hmi")
        self._thread.start()
        self._ready.wait(timeout)
        if self._error is not None:
            raise self._error
        return self

    def stop(self, timeout: float = 3.0) -> None:
        loop = self._loop
        if loop is not None and loop.is_running():
            loop.call_soon_threadsafe(loop.stop)
        if self._thread is not None:
            self._thread.join(timeout)

    def _run(self) -> None:
        loop = self._loop = asyncio.new_event_loop()
        try:
            if self.unix_path:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(self.unix_path)  # left by an earlier panel of this run
                self._unix = loop.run_until_complete(
                    asyncio.start_unix_server(self._client, path=self.unix_path))
            if self.host:
                self._server = loop.run_until_complete(
                    asyncio.start_server(self._client, self.host, self._port))
        except BaseException as exc:  # bind failed: start() re-raises it
            self._error = exc
            self._ready.set()
            loop.close()
            return
        self._ready.set()
        try:
            loop.run_forever()
        finally:
            for srv in (self._server, self._unix):
                if srv is not None:
                    srv.close()
            for t in asyncio.all_tasks(loop):
                t.cancel()
            loop.run_until_complete(asyncio.sleep(0))
            loop.close()

    # -- snapshot -------------------------------------------------------------------------------
    def snapshot_bytes(self) -> bytes:
        t, data = self._cache
        now = time.monotonic()
        if now - t > 0.5 / STREAM_HZ or not data:
            snap = self.state.snapshot()
            snap["hmi"] = {"streams": self.streams, "requests": self.requests,
                           "refused": self.refused, "token_set": self.token is not None}
            data = json.dumps(snap, separators=(",", ":")).encode()
            self._cache = (now, data)
        return data

    # -- HTTP -----------------------------------------------------------------------------------
    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            await self._handle(reader, writer)
        except (ConnectionError, asyncio.IncompleteReadError, asyncio.LimitOverrunError):
            pass
        except Exception:  # a bad request never takes the server down
            log.exception("HMI request failed")
        finally:
            try:
                writer.close()
            except Exception:
                pass

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        head = await reader.readuntil(b"\r\n\r\n")
        if len(head) > MAX_HEADER:
            return await self._send(writer, 413, b"header too large\n")
        lines = head.decode("latin-1").split("\r\n")
        try:
            method, target, _ = lines[0].split(" ", 2)
        except ValueError:
            return await self._send(writer, 400, b"bad request line\n")
        headers = {}
        for ln in lines[1:]:
            if ":" in ln:
                k, v = ln.split(":", 1)
                headers[k.strip().lower()] = v.strip()
        self.requests += 1
        path = target.split("?", 1)[0]
        if method == "GET":
            if path in ("/", "/index.html"):
                return await self._file(writer, "index.html")
            if path.startswith("/static/"):
                return await self._file(writer, path[len("/static/"):])
            if path == "/api/state":
                return await self._send(writer, 200, self.snapshot_bytes(), "application/json")
            if path == "/api/stream":
                return await self._stream(writer)
            return await self._send(writer, 404, b"not found\n")
        if method == "POST" and path == "/api/set":
            try:
                n = int(headers.get("content-length", "0"))
            except ValueError:
                return await self._send(writer, 400, b"bad Content-Length\n")
            if n > MAX_BODY or n < 0:
                return await self._send(writer, 413, b"body too large\n")
            body = await reader.readexactly(n)
            return await self._set(writer, headers, body)
        return await self._send(writer, 405, b"method not allowed\n")

    async def _send(self, writer: asyncio.StreamWriter, code: int, body: bytes,
                    ctype: str = "text/plain; charset=utf-8") -> None:
        writer.write((f"HTTP/1.1 {code} {_REASON.get(code, '')}\r\nContent-Type: {ctype}\r\n"
                      f"Content-Length: {len(body)}\r\nCache-Control: no-store\r\n"
                      "Connection: close\r\n\r\n").encode() + body)
        await writer.drain()

    async def _json(self, writer: asyncio.StreamWriter, code: int, obj: Any) -> None:
        await self._send(writer, code, json.dumps(obj).encode(), "application/json")

    async def _file(self, writer: asyncio.StreamWriter, name: str) -> None:
        p = (STATIC / name).resolve()
        if p.parent != STATIC.resolve() or not p.is_file():
            return await self._send(writer, 404, b"not found\n")
        await self._send(writer, 200, p.read_bytes(),
                         _TYPES.get(p.suffix, "application/octet-stream"))

    async def _stream(self, writer: asyncio.StreamWriter) -> None:
        if self.streams >= MAX_STREAMS:
            return await self._send(writer, 503, b"too many HMI streams\n")
        self.streams += 1
        try:
            writer.write(b"HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\n"
                         b"Cache-Control: no-store\r\nConnection: keep-alive\r\n\r\n")
            period = 1.0 / STREAM_HZ
            loop = asyncio.get_running_loop()
            nxt = loop.time()
            while True:
                writer.write(b"data: " + self.snapshot_bytes() + b"\n\n")
                await writer.drain()
                nxt += period
                delay = nxt - loop.time()
                if delay < 0:  # fell behind (a slow browser): no catching up in a burst
                    nxt, delay = loop.time(), 0
                await asyncio.sleep(delay)
        finally:
            self.streams -= 1

    async def _set(self, writer: asyncio.StreamWriter, headers: dict[str, str],
                   body: bytes) -> None:
        given = headers.get("x-hmi-token", "")
        if self.token is None or not hmac.compare_digest(given.encode(), self.token.encode()):
            self.refused += 1
            log.warning("HMI change refused: %s operator token", "no" if not given else "wrong")
            return await self._json(writer, 403, {"ok": False,
                                                  "error": "operator token required"})
        try:
            changes = json.loads(body or b"null")
        except ValueError:
            return await self._json(writer, 400, {"ok": False, "error": "body is not JSON"})
        peer = writer.get_extra_info("peername")
        who = f"{peer[0]}:{peer[1]}" if isinstance(peer, tuple) else "hmi"
        loop = asyncio.get_running_loop()
        try:  # SDO waits for the CN: in a worker thread, never in the event loop
            done = await loop.run_in_executor(None, self.controls.apply, changes, who)
        except ChangeError as exc:
            return await self._json(writer, 400, {"ok": False, "error": str(exc)})
        self._cache = (0.0, b"")  # the next snapshot shows the change
        await self._json(writer, 200, {"ok": True, "applied": done})
