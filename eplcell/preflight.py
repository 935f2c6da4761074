"""Before the cell starts: is everything it will bind free? A clash found here is one line that
says what holds the port and what to do, not an appliance's traceback seconds later."""
from __future__ import annotations

import socket
from dataclasses import dataclass

from eplcell.topology import NodeSettings


class CellStartError(RuntimeError):
    """The cell cannot start here; the message is one line that says what to do."""


@dataclass(frozen=True)
class Port:
    what: str  # who needs it, for the message
    proto: str  # "tcp" | "udp"
    host: str
    port: int


def ports_needed(settings: dict[str, NodeSettings]) -> list[Port]:
    """What the appliances will bind on the host's own network (a loopback cell; in
    namespaces every appliance has a stack of its own)."""
    out = []
    for s in settings.values():
        if s.netns:
            continue
        if s.udp:
            host, port = s.udp.rsplit(":", 1)
            out.append(Port(f"{s.name}'s POWERLINK/UDP port", "udp", host, int(port)))
        for ep in s.zenoh_listen:
            hostport = ep.split("/", 1)[1]
            host, port = hostport.rsplit(":", 1)
            out.append(Port(f"{s.name}'s zenoh endpoint", "tcp", host, int(port)))
        if s.modbus_listen:
            host, port = s.modbus_listen.rsplit(":", 1)
            out.append(Port(f"{s.name}'s Modbus/TCP server", "tcp", host, int(port)))
    return out


def check_ports(ports: list[Port]) -> None:
    """:class:`CellStartError` for the first port that cannot be bound."""
    for p in ports:
        kind = socket.SOCK_STREAM if p.proto == "tcp" else socket.SOCK_DGRAM
        with socket.socket(socket.AF_INET, kind) as s:
            if p.proto == "tcp":  # a closing connection (TIME_WAIT) does not count
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((p.host, p.port))
            except OSError as exc:
                raise CellStartError(f"{p.what} {p.host}:{p.port}/{p.proto} is taken "
                                     f"({exc.strerror}){holder(p)}") from None


def holder(p: Port) -> str:
    """Who holds the port, and what to do about it (as much as can be found)."""
    try:
        import psutil

        conns = psutil.net_connections(kind=p.proto + "4")
    except (ImportError, OSError, psutil.Error):
        conns = []
    for c in conns:
        if c.laddr and c.laddr.port == p.port and c.laddr.ip in (p.host, "0.0.0.0") and c.pid:
            try:
                cmd = " ".join(" ".join(psutil.Process(c.pid).cmdline()[:4]).split())
            except psutil.Error:
                cmd = "?"
            cmd = cmd if len(cmd) <= 80 else cmd[:77] + "..."
            if "appliances." in cmd or "eplcell" in cmd:
                return (f" by pid {c.pid} ({cmd}): another cell is running, or a killed "
                        f"`eplcell up` left it: stop it (kill {c.pid}), or run this cell as "
                        "root (each appliance in a namespace of its own)")
            return f" by pid {c.pid} ({cmd}): stop it, or free the port"
    return ": free it (another cell still running? `eplcell up` as root uses namespaces)"
