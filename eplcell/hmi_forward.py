"""The HMI in the user's own browser: a TCP listener on the host's loopback that forwards each
connection to the panel's HMI on its UNIX socket in the run folder (``hmi.sock``).

A UNIX socket is a file, so this works whatever namespace the panel runs in: its own network
namespace (raw Ethernet, as root), loopback (UDP), or a user namespace the orchestrator cannot
enter. The forwarder only copies bytes; viewing stays open and every change still needs the
operator token, checked by the panel. It runs in `eplcell up`'s process, never in a node's.
"""
from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
from pathlib import Path

#: the HMI's port on the host; when it is taken, the next free one of the following
DEFAULT_PORT = 8080
PORT_TRIES = 20
_NOT_YET = (b"HTTP/1.1 503 Service Unavailable\r\nContent-Type: text/plain; charset=utf-8\r\n"
            b"Content-Length: 37\r\nRetry-After: 1\r\nConnection: close\r\n\r\n"
            b"the panel's HMI is not up yet: retry\n")


def bind_free_port(host: str, port: int, tries: int = PORT_TRIES) -> socket.socket:
    """A listening TCP socket on the first free port of ``port .. port + tries - 1``."""
    last: OSError | None = None
    for p in range(port, port + tries):
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.bind((host, p))
            s.listen(64)
            return s
        except OSError as exc:
            s.close()
            last = exc
    raise OSError(f"no free port on {host} in {port}..{port + tries - 1} ({last})")


class HmiForwarder:
    """``start()`` binds (OSError when no port is free) and serves in a daemon thread."""

    def __init__(self, unix_path: str | Path, host: str = "127.0.0.1",
                 port: int = DEFAULT_PORT) -> None:
        self.unix_path, self.host, self._want = str(unix_path), host, port
        self.port = 0
        self.connections = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def start(self) -> "HmiForwarder":
        sock = bind_free_port(self.host, self._want)
        self.port = sock.getsockname()[1]
        self._thread = threading.Thread(target=self._run, args=(sock,), daemon=True,
                                        name="hmi-forward")
        self._thread.start()
        self._ready.wait(5)
        return self

    def stop(self) -> None:
        loop = self._loop
        if loop is not None and loop.is_running():
            loop.call_soon_threadsafe(loop.stop)
        if self._thread is not None:
            self._thread.join(3)

    def _run(self, sock: socket.socket) -> None:
        loop = self._loop = asyncio.new_event_loop()
        server = loop.run_until_complete(asyncio.start_server(self._client, sock=sock))
        self._ready.set()
        try:
            loop.run_forever()
        finally:
            server.close()
            for t in asyncio.all_tasks(loop):
                t.cancel()
            loop.run_until_complete(asyncio.sleep(0))
            loop.close()

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.connections += 1
        try:
            up_r, up_w = await asyncio.open_unix_connection(self.unix_path)
        except OSError:  # the panel is starting (or restarting): say so, do not hang
            with contextlib.suppress(OSError):
                writer.write(_NOT_YET)
                await writer.drain()
            writer.close()
            return
        await asyncio.gather(_copy(reader, up_w), _copy(up_r, writer))


async def _copy(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
    """Bytes from src to dst until either end closes; then dst is closed too."""
    try:
        while data := await src.read(65536):
            dst.write(data)
            await dst.drain()
    except (OSError, asyncio.IncompleteReadError):
        pass
    finally:
        with contextlib.suppress(OSError, RuntimeError):
            dst.close()
