"""Real-time set-up of a node process: SCHED_FIFO, mlockall, CPU affinity, timer slack and
/dev/cpu_dma_latency, as Linux real-time practice does them, each where permitted."""
from __future__ import annotations

import ctypes
import ctypes.util
import os
import struct
from dataclasses import dataclass, field

_PR_SET_TIMERSLACK = 29


def set_timer_slack(ns: int = 1) -> bool:
    """Lower this thread's timer slack so sleeps wake close to their deadline."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) == 0
    except OSError:
        return False


#: EEVDF's shortest slice (Linux >= 6.12 takes sched_attr.sched_runtime as a fair task's slice)
SHORT_SLICE_NS = 100_000
_SYS_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274}
_SCHED_ATTR = struct.Struct("IIQiIQQQII")  # struct sched_attr, SCHED_ATTR_SIZE_VER1 (56 bytes)


def request_short_slice(ns: int = SHORT_SLICE_NS) -> bool:
    """Ask the fair scheduler for a short slice for this thread; no privilege needed.

    Without SCHED_FIFO (a plain user) a node's cycle thread is an ordinary task: woken by its
    PReq it may wait until the running task's slice (milliseconds) ends, and a CN that misses
    its PRes timeout often enough is dropped. EEVDF gives a task with a short slice an early
    deadline, so it preempts on wake-up. Kernels before 6.12 ignore the value for fair tasks.
    """
    nr = _SYS_SCHED_SETATTR.get(os.uname().machine)
    if nr is None:
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return False
    attr = ctypes.create_string_buffer(_SCHED_ATTR.pack(
        _SCHED_ATTR.size, os.SCHED_OTHER, 0, os.getpriority(os.PRIO_PROCESS, 0), 0, ns,
        0, 0, 0, 0))
    return libc.syscall(nr, 0, attr, 0) == 0


@dataclass
class RtReport:
    """What ``--rt`` could and could not apply, for the log."""

    applied: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        return (f"rt: applied {', '.join(self.applied) or 'nothing'}"
                + (f"; could not apply {', '.join(self.refused)}" if self.refused else ""))


_dma_latency_fd: int | None = None


def apply_realtime(priority: int = 80, cpu: int | None = None) -> RtReport:
    """What Linux real-time practice does, where permitted: SCHED_FIFO, mlockall, CPU
    affinity, and /dev/cpu_dma_latency held at 0 (no deep C-states) while the process runs."""
    global _dma_latency_fd
    rep = RtReport()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        rep.applied.append(f"SCHED_FIFO {priority}")
    except (PermissionError, OSError) as exc:
        rep.refused.append(f"SCHED_FIFO ({exc.strerror or exc})")
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(3) == 0:  # MCL_CURRENT | MCL_FUTURE
            rep.applied.append("mlockall")
        else:
            rep.refused.append(f"mlockall ({os.strerror(ctypes.get_errno())})")
    except OSError as exc:
        rep.refused.append(f"mlockall ({exc})")
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            rep.applied.append(f"CPU {cpu}")
        except OSError as exc:
            rep.refused.append(f"affinity ({exc.strerror})")
    try:
        fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
        os.write(fd, (0).to_bytes(4, "little"))
        _dma_latency_fd = fd  # the request holds while the fd stays open
        rep.applied.append("cpu_dma_latency 0")
    except OSError as exc:
        rep.refused.append(f"cpu_dma_latency ({exc.strerror})")
    if set_timer_slack(1):
        rep.applied.append("timer slack 1 ns")
    return rep
