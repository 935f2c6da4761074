"""Test hosts: the cell's POWERLINK segment built from Linux network namespaces.

A :class:`Segment` makes one *bridge* namespace holding a Linux bridge ``br0`` and one namespace
per node. Each node gets a veth pair: its end is ``epl0`` inside the node's namespace, with the
node's MAC (``02:45:50:4C:00:NN``, :func:`epl.transport.raw.node_mac`) and IPv4 address; the peer
(``n<N>``) is a port of the bridge. So frames between nodes are real Ethernet frames crossing real
veths and a real bridge, and Modbus/TCP or zenoh can cross the same segment over IPv4.

PRes: every CN here drops the other CNs' PRes (a POWERLINK NIC's frame filter), but a bridge
floods a multicast to every port, and each copy costs the *sender* a veth crossing and a socket
filter per receiving port: with N CNs each PRes cost O(N), the cycle O(N²). So the bridge holds a
permanent entry for the PRes group (C_DLL_MULTICAST_PRES) to the MN's port only (``pres_to``;
``pres_to=None`` floods it, as a hub). A capture at the bridge's ingress (:meth:`Segment.capture`)
sees every PRes all the same; a capture on a CN's own ``epl0`` no longer shows the other CNs'.

Addresses: POWERLINK node N is ``192.168.100.N/23``; a plain host (``hosts=("vision_pc",)``, no
node ID) is ``192.168.101.I/23`` (I = 1, 2, ... in order) with MAC ``02:45:50:4C:01:II``. These
addresses exist only inside the segment's namespaces; nothing is added to the host's own
namespace, and nothing there can reach them. IPv6 is off in the segment to keep it quiet.

Names are ``<prefix>-<pid>-<random>-<role>`` so parallel runs never clash and leftovers of a dead
process can be recognised: :func:`cleanup_stale` removes those whose creator is gone. A segment
is removed on ``close``/``with`` exit, on exception, at interpreter exit (atexit) and on
SIGTERM/SIGHUP (handlers installed from the main thread, chained to the previous handler, which
then runs as before: the default one still terminates the process). Only SIGKILL leaves
namespaces behind; the next Segment opened with the same prefix removes them.

Running code in a node: ``seg.popen(node, argv)`` (``ip netns exec``), ``seg.call(node, fn,
*args)`` (a forked child that enters the namespace), or ``with seg.inside(node):`` which moves only
the calling *thread* into the namespace, e.g. to open sockets there: a socket stays in the
namespace it was created in.
"""
from __future__ import annotations

import atexit
import contextlib
import ctypes
import multiprocessing
import os
import secrets
import shutil
import signal
import subprocess
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

from epl.constants import MAC_PRES, NODE_CAMERA, NODE_DRIVE, NODE_IO, NODE_MN
from epl.transport.base import check_node_id
from epl.transport.raw import NODE_MAC_PREFIX, format_mac, node_mac

NETNS_DIR = "/run/netns"
CLONE_NEWNET = 0x40000000
#: the interface name of every node's segment port
NODE_IFNAME = "epl0"
BRIDGE_IFNAME = "br0"
SUBNET_PREFIX_LEN = 23
DEFAULT_PREFIX = "eplcell"
CELL_NODES: tuple[int, ...] = (NODE_MN, NODE_CAMERA, NODE_DRIVE, NODE_IO)

NodeKey = int | str


class NetnsError(RuntimeError):
    """An ``ip`` command building or removing a segment failed."""


@dataclass(frozen=True, slots=True)
class Host:
    """One namespace on the segment: a POWERLINK node (int key) or a plain host (str key)."""

    key: NodeKey
    netns: str
    mac: bytes
    ipv4: str
    #: the bridge port of this host, in the bridge namespace
    port: str
    ifname: str = NODE_IFNAME


def node_ipv4(node_id: int) -> str:
    """Segment IPv4 address of POWERLINK node `node_id`."""
    return f"192.168.100.{check_node_id(node_id)}"


# -- low level ------------------------------------------------------------------------------------
_libc = ctypes.CDLL(None, use_errno=True)


def _setns(fd: int) -> None:
    if _libc.setns(fd, CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise OSError(err, f"setns: {os.strerror(err)}")


@contextlib.contextmanager
def enter_netns(path: str) -> Iterator[None]:
    """Move the calling thread into the network namespace at `path`, and back on exit."""
    back = os.open("/proc/thread-self/ns/net", os.O_RDONLY | os.O_CLOEXEC)
    try:
        target = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        try:
            _setns(target)
        finally:
            os.close(target)
        try:
            yield
        finally:
            _setns(back)
    finally:
        os.close(back)


def _ip(args: Sequence[str], batch: Iterable[str] = (), *, check: bool = True,
        tool: str = "ip") -> None:
    """Run ``ip [args] -batch -`` with `batch` lines (or plain ``ip args`` without a batch);
    ``tool="bridge"``: the same with iproute2's ``bridge``."""
    lines = list(batch)
    argv = [tool, *args, *(["-batch", "-"] if lines else [])]
    proc = subprocess.run(
        argv, input="\n".join(lines) + "\n" if lines else None, capture_output=True, text=True
    )
    if check and proc.returncode != 0:
        raise NetnsError(f"{' '.join(argv)} failed: {proc.stderr.strip() or proc.returncode}")


def _netns_names() -> list[str]:
    try:
        return sorted(os.listdir(NETNS_DIR))
    except FileNotFoundError:
        return []


def _pids_in(names: Iterable[str]) -> list[int]:
    """Processes whose main thread is in one of the namespaces (as ``ip netns pids``), not us."""
    targets = set()
    for name in names:
        with contextlib.suppress(FileNotFoundError):
            st = os.stat(os.path.join(NETNS_DIR, name))
            targets.add((st.st_dev, st.st_ino))
    me, pids = os.getpid(), []
    for entry in os.listdir("/proc") if targets else ():
        if not entry.isdigit() or int(entry) == me:
            continue
        try:
            st = os.stat(f"/proc/{entry}/ns/net")
        except OSError:
            continue
        if (st.st_dev, st.st_ino) in targets:
            pids.append(int(entry))
    return pids


def _remove_netns(names: Iterable[str]) -> None:
    """Kill what still runs in the namespaces, then delete them (missing ones are fine)."""
    names = [n for n in names if os.path.exists(os.path.join(NETNS_DIR, n))]
    for pid in _pids_in(names):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)
    if names:
        _ip(["-force"], (f"netns delete {n}" for n in names), check=False)


def pid_alive(pid: int) -> bool:
    """The process exists and has not exited (a zombie, not yet reaped, is not alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def cleanup_stale(prefix: str = DEFAULT_PREFIX, *, force: bool = False) -> list[str]:
    """Remove namespaces ``<prefix>-<pid>-...`` whose creating process is gone (all if `force`).

    Returns the names removed. Namespaces of live processes are left alone unless `force`.
    """
    stale = []
    for name in _netns_names():
        head, sep, rest = name.partition(f"{prefix}-")
        if head or not sep:
            continue
        pid = rest.split("-", 1)[0]
        if force or not pid.isdigit() or not pid_alive(int(pid)):
            stale.append(name)
    _remove_netns(stale)
    return stale


@cache
def netns_unavailable_reason() -> str | None:
    """Why segments cannot be built here (None when they can): not root, no ``ip``, no veth…"""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "iproute2 (ip) is not installed (apt-get install iproute2)"
    cleanup_stale("eplprobe")
    probe = f"eplprobe-{os.getpid()}-{secrets.token_hex(3)}"
    try:
        _ip(["netns", "add", probe])
        _ip(["-n", probe], ["link add v0 type veth peer name v1", "link add b0 type bridge"])
    except (NetnsError, OSError) as exc:
        return f"cannot build a veth/bridge segment in a network namespace: {exc}"
    finally:
        _remove_netns([probe])
    return None


# -- cleanup on exit and signals ------------------------------------------------------------------
_LIVE: set[Segment] = set()
_LIVE_LOCK = threading.RLock()
_PREVIOUS: dict[int, Any] = {}
_HANDLED_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
_installed = False


def _close_all() -> None:
    with _LIVE_LOCK:
        live = list(_LIVE)
    for seg in live:
        with contextlib.suppress(Exception):
            seg.close()


def _on_signal(signum: int, frame: Any) -> None:
    _close_all()
    previous = _PREVIOUS.get(signum, signal.SIG_DFL)
    if callable(previous):
        previous(signum, frame)
        return
    # default action: terminate with this signal, as if we had never caught it
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


def _install_handlers() -> None:
    global _installed
    if _installed or threading.current_thread() is not threading.main_thread():
        return
    _installed = True
    atexit.register(_close_all)
    for signum in _HANDLED_SIGNALS:
        previous = signal.getsignal(signum)
        if previous is signal.SIG_IGN or previous is None:
            continue  # someone chose to survive this signal (or set a C handler): leave it
        _PREVIOUS[signum] = previous
        signal.signal(signum, _on_signal)


# -- the segment ----------------------------------------------------------------------------------
def _call_in_child(path: str, conn: Any, fn: Callable[..., Any], args: tuple, kwargs: dict) -> None:
    # The inherited _on_signal handler stays: it closes only segments this process created, and
    # resetting it here would lose a signal that arrived during the fork.
    try:
        fd = os.open(path, os.O_RDONLY)
        _setns(fd)
        os.close(fd)
        conn.send((True, fn(*args, **kwargs)))
    except BaseException as exc:  # the parent re-raises it
        conn.send((False, exc))
    finally:
        conn.close()


class Segment:
    """The POWERLINK segment of the cell in network namespaces (see the module docstring)."""

    def __init__(
        self,
        nodes: Iterable[int] = CELL_NODES,
        hosts: Iterable[str] = (),
        *,
        prefix: str = DEFAULT_PREFIX,
        ipv6: bool = False,
        pres_to: Iterable[NodeKey] | None = (NODE_MN,),
    ) -> None:
        if not prefix or not prefix.replace("_", "").isalnum():
            raise ValueError(f"netns prefix must be letters/digits, got {prefix!r}")
        self.prefix = prefix
        self.run_id = f"{prefix}-{os.getpid()}-{secrets.token_hex(2)}"
        self.bridge_netns = f"{self.run_id}-br"
        self._ipv6 = ipv6
        #: the hosts the bridge forwards the PRes group to (None: to every port, as a hub)
        self.pres_to = None if pres_to is None else tuple(pres_to)
        self.hosts: dict[NodeKey, Host] = {}
        for n in nodes:
            n = check_node_id(n)
            self.hosts[n] = Host(n, f"{self.run_id}-n{n}", node_mac(n), node_ipv4(n), f"n{n}")
        for i, name in enumerate(hosts, start=1):
            if not name.replace("_", "").isalnum() or name in self.hosts or i > 254:
                raise ValueError(f"bad or duplicate host name {name!r}")
            mac = NODE_MAC_PREFIX[:4] + bytes((1, i))
            self.hosts[name] = Host(name, f"{self.run_id}-h{i}", mac, f"192.168.101.{i}", f"h{i}")
        if not self.hosts:
            raise ValueError("a segment needs at least one node")
        self._procs: list[subprocess.Popen[Any] | multiprocessing.Process] = []
        #: only the creating process removes the segment (a forked child inherits the object)
        self._owner = os.getpid()
        self._open = False

    # -- building and removing -----------------------------------------------------------------
    def open(self) -> Segment:
        reason = netns_unavailable_reason()
        if reason:
            raise NetnsError(reason)
        cleanup_stale(self.prefix)
        with _LIVE_LOCK:
            _install_handlers()
            _LIVE.add(self)
        self._open = True
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def _build(self) -> None:
        namespaces = [self.bridge_netns, *(h.netns for h in self.hosts.values())]
        _ip([], (f"netns add {n}" for n in namespaces))
        if not self._ipv6:
            for n in namespaces:  # before the veths arrive, so they are born without IPv6
                with enter_netns(os.path.join(NETNS_DIR, n)):
                    for scope in ("all", "default"):
                        with open(f"/proc/sys/net/ipv6/conf/{scope}/disable_ipv6", "w") as f:
                            f.write("1")
        bridge = [
            "link set lo up",
            f"link add {BRIDGE_IFNAME} type bridge forward_delay 0 stp_state 0",
            f"link set {BRIDGE_IFNAME} up",
        ]
        for h in self.hosts.values():
            bridge += [
                f"link add {h.port} type veth peer name {h.ifname} netns {h.netns}",
                f"link set {h.port} master {BRIDGE_IFNAME} up",
            ]
        _ip(["-n", self.bridge_netns], bridge)
        self._forward_pres()
        for h in self.hosts.values():
            _ip(
                ["-n", h.netns],
                [
                    "link set lo up",
                    f"link set {h.ifname} address {format_mac(h.mac)}",
                    f"address add {h.ipv4}/{SUBNET_PREFIX_LEN} dev {h.ifname}",
                    f"link set {h.ifname} up",
                ],
            )

    def _forward_pres(self) -> None:
        """The bridge's permanent multicast entries for the PRes group (see the module
        docstring): the listed hosts' ports get it, no other port. Without an entry (no listed
        host on this segment, or ``pres_to=None``) the bridge floods it."""
        entries = [f"mdb add dev {BRIDGE_IFNAME} port {self.hosts[k].port} "
                   f"grp {format_mac(MAC_PRES)} permanent"
                   for k in self.pres_to or () if k in self.hosts]
        if entries:
            _ip(["-n", self.bridge_netns], entries, tool="bridge")

    def close(self) -> None:
        """Stop every process started here and delete the namespaces; safe to call twice."""
        # Re-entrant on purpose: a SIGTERM arriving during close runs close again to the end
        # before the process dies, so _open is cleared only once everything is gone.
        if not self._open or os.getpid() != self._owner:
            return
        for proc in list(self._procs):
            self._stop(proc)
        self._procs.clear()
        _remove_netns([self.bridge_netns, *(h.netns for h in self.hosts.values())])
        self._open = False
        with _LIVE_LOCK:
            _LIVE.discard(self)

    @staticmethod
    def _stop(proc: subprocess.Popen[Any] | multiprocessing.Process) -> None:
        with contextlib.suppress(Exception):
            if isinstance(proc, subprocess.Popen):
                if proc.poll() is None:
                    with contextlib.suppress(ProcessLookupError, PermissionError):
                        os.killpg(proc.pid, signal.SIGTERM)
                    try:
                        proc.wait(timeout=2)
                    except subprocess.TimeoutExpired:
                        with contextlib.suppress(ProcessLookupError, PermissionError):
                            os.killpg(proc.pid, signal.SIGKILL)
                        proc.wait(timeout=2)
            elif proc.is_alive():
                proc.terminate()
                proc.join(2)
                if proc.is_alive():
                    proc.kill()
                    proc.join(2)

    def __enter__(self) -> Segment:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- using ------------------------------------------------------------------------------
    def host(self, node: NodeKey) -> Host:
        try:
            return self.hosts[node]
        except KeyError:
            raise KeyError(f"{node!r} is not on this segment ({', '.join(map(str, self.hosts))})")

    def netns_name(self, node: NodeKey) -> str:
        return self.host(node).netns

    def netns_path(self, node: NodeKey) -> str:
        """Path of the node's namespace (for setns, ``nsenter --net=``, ``ip netns exec``)."""
        return os.path.join(NETNS_DIR, self.host(node).netns)

    @contextlib.contextmanager
    def inside(self, node: NodeKey | None) -> Iterator[Host | None]:
        """Run the with-block's calling thread in `node`'s namespace (None: the bridge's)."""
        path = os.path.join(NETNS_DIR, self.bridge_netns) if node is None else self.netns_path(node)
        with enter_netns(path):
            yield None if node is None else self.host(node)

    def popen(self, node: NodeKey, argv: Sequence[str], **kwargs: Any) -> subprocess.Popen[Any]:
        """Start `argv` in the node's namespace; it is stopped (its process group) on close.

        Keyword arguments go to ``subprocess.Popen``; it starts its own session by default so
        that close can stop the whole process tree.
        """
        kwargs.setdefault("start_new_session", True)
        proc = subprocess.Popen(["ip", "netns", "exec", self.netns_name(node), *argv], **kwargs)
        self._procs.append(proc)
        return proc

    def process(
        self, node: NodeKey, target: Callable[..., Any], *args: Any, **kwargs: Any
    ) -> multiprocessing.Process:
        """Start ``target(*args, **kwargs)`` in a forked child inside the node's namespace."""
        path = self.netns_path(node)
        ctx = multiprocessing.get_context("fork")
        parent, child = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_call_in_child, args=(path, child, target, args, kwargs))
        proc.start()
        child.close()
        proc.result_pipe = parent  # type: ignore[attr-defined]
        self._procs.append(proc)
        return proc

    def call(
        self, node: NodeKey, fn: Callable[..., Any], *args: Any, timeout: float = 30, **kwargs: Any
    ) -> Any:
        """``fn(*args, **kwargs)`` run in a child inside the node's namespace; its result or
        exception (both must pickle)."""
        proc = self.process(node, fn, *args, **kwargs)
        pipe = proc.result_pipe  # type: ignore[attr-defined]
        try:
            if not pipe.poll(timeout):
                raise TimeoutError(f"{getattr(fn, '__name__', fn)} in {node!r}: no result in {timeout} s")
            ok, value = pipe.recv()
        finally:
            pipe.close()
            self._stop(proc)
            self._procs.remove(proc)
        if not ok:
            raise value
        return value

    def capture(self, **kwargs: Any) -> Any:
        """A :class:`~epl.transport.raw.RawCapture` seeing each frame of the segment once, as it
        enters the bridge, stamped by the kernel."""
        from epl.transport.raw import RawCapture

        with self.inside(None):
            return RawCapture(None, ingress_only=True, exclude=(BRIDGE_IFNAME, "lo"), **kwargs)

    def __repr__(self) -> str:
        return f"<Segment {self.run_id} {list(self.hosts)}{'' if self._open else ' closed'}>"
