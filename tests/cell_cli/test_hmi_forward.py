"""The HMI's forwarder: the host's 127.0.0.1 to the panel's UNIX socket (real sockets)."""
from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import pytest

from eplcell.hmi_forward import HmiForwarder, bind_free_port
from tests.helpers import http_get, wait_for


class UnixHttp(threading.Thread):
    """A stand-in for the panel's HMI on a UNIX socket: answers every request with its own
    request line, or streams 5 events for /stream."""

    def __init__(self, path: Path) -> None:
        super().__init__(daemon=True)
        self.srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.srv.bind(str(path))
        self.srv.listen(8)

    def run(self) -> None:
        while True:
            try:
                c, _ = self.srv.accept()
            except OSError:
                return
            threading.Thread(target=self.serve, args=(c,), daemon=True).start()

    def serve(self, c: socket.socket) -> None:
        with c:
            head = b""
            while b"\r\n\r\n" not in head:
                head += c.recv(4096)
            line = head.split(b"\r\n", 1)[0]
            if b"/stream" in line:
                c.sendall(b"HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\n\r\n")
                for i in range(5):
                    c.sendall(b"data: %d\n\n" % i)
                    time.sleep(0.02)
                return
            c.sendall(b"HTTP/1.1 200 OK\r\nContent-Length: %d\r\nConnection: close\r\n\r\n"
                      % len(line) + line)

    def close(self) -> None:
        self.srv.close()


@pytest.fixture
def sock_path(tmp_path: Path) -> Path:
    return tmp_path / "hmi.sock"


def test_requests_and_streams_pass_through(sock_path: Path) -> None:
    panel = UnixHttp(sock_path)
    panel.start()
    fwd = HmiForwarder(sock_path, port=0).start()
    try:
        assert fwd.url.startswith("http://127.0.0.1:") and fwd.port > 0
        assert http_get(fwd.url + "api/state?x=1") == (200, b"GET /api/state?x=1 HTTP/1.1")
        code, body = http_get(fwd.url + "stream")
        assert code == 200 and body == b"".join(b"data: %d\n\n" % i for i in range(5))
        assert fwd.connections == 2
    finally:
        fwd.stop()
        panel.close()


def test_no_panel_yet_is_a_503_not_a_hang(sock_path: Path) -> None:
    fwd = HmiForwarder(sock_path, port=0).start()
    try:
        code, body = http_get(fwd.url)
        assert code == 503 and b"not up yet" in body
        panel = UnixHttp(sock_path)  # the panel comes up: the next request reaches it
        panel.start()
        wait_for(lambda: http_get(fwd.url)[0] == 200, 5, "the panel behind the forwarder")
        panel.close()
    finally:
        fwd.stop()


def test_a_taken_port_gives_the_next_free_one(sock_path: Path) -> None:
    taken = bind_free_port("127.0.0.1", 41000, 200)
    port = taken.getsockname()[1]
    try:
        fwd = HmiForwarder(sock_path, port=port).start()
        try:
            assert port < fwd.port < port + 20
        finally:
            fwd.stop()
    finally:
        taken.close()
