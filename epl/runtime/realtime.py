"""Real-time set-up of a node process: SCHED_FIFO, mlockall, CPU affinity, timer slack,
/dev/cpu_dma_latency and no transparent huge pages, as Linux real-time practice does them,
each where permitted."""
from __future__ import annotations

import ctypes
import ctypes.util
import errno
import os
from dataclasses import dataclass, field

_PR_SET_TIMERSLACK = 29
_PR_SET_THP_DISABLE = 41


def _prctl(option: int, arg: int) -> bool:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(option, ctypes.c_ulong(arg), 0, 0, 0) == 0
    except OSError:
        return False


def set_timer_slack(ns: int = 1) -> bool:
    """Lower this thread's timer slack so sleeps wake close to their deadline."""
    return _prctl(_PR_SET_TIMERSLACK, ns)


def disable_transparent_hugepages() -> bool:
    """No transparent huge pages for this process and the processes it starts
    (PR_SET_THP_DISABLE: kept across fork and exec; no privilege needed).

    numpy asks for huge pages on its large arrays (madvise, the kernel's default mode), and the
    kernel's khugepaged thread then collapses the plant's buffers into 2 MiB pages, every 10 s,
    copying for up to 3.6 ms at a time. On a kernel without full preemption (this machine's
    PREEMPT_NONE) nothing runs on that core meanwhile, not even a SCHED_FIFO node: in
    `perf sched` the camera's thread waited 3.3 ms to run, three times in 40 ms, and the MN
    missed its PRes (docs/BENCHMARKS.md, "khugepaged"). Real-time tuning guides turn THP
    off for the same reason."""
    return _prctl(_PR_SET_THP_DISABLE, 1)


@dataclass
class RtReport:
    """What ``--rt`` could and could not apply, for the log."""

    applied: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)

    def __str__(self) -> str:
        return (f"rt: applied {', '.join(self.applied) or 'nothing'}"
                + (f"; could not apply {', '.join(self.refused)}" if self.refused else ""))


#: SCHED_FIFO priorities of the node processes. The MN's cycle paces every node, so it runs
#: above the CNs: at one priority for all, a CN's thread running on the core the MN woke on
#: (a zenoh callback, a camera batch) kept it there until it blocked (FIFO threads of one
#: priority do not preempt each other), the SoC left late and cycles were skipped. Every thread
#: of a process shares its priority: a side thread below the cycle thread, holding the GIL
#: the cycle thread needs, would be preempted by the other processes and stall it (tried:
#: docs/BENCHMARKS.md, "The panel's status snapshot"). The plant runs below both (70).
MN_PRIORITY = 85
CN_PRIORITY = 80

_dma_latency_fd: int | None = None


#: <sys/mman.h>
MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4


def lock_memory() -> str | None:
    """No page of the process is paged out (the host's DAMON pageout scheme pages out cold
    ones) or faulted in after it was first touched. None when done, else why not.

    mlockall(MCL_CURRENT | MCL_ONFAULT), then mlockall(MCL_FUTURE): what is mapped already is
    locked as it is touched, what is mapped later is filled in and locked when it is mapped.
    Filled in at once, the mappings made before the call (OpenBLAS's 32 MiB buffer and 8 MiB
    worker stack, which no node touches, numpy's and zenoh's libraries) held a CN at 200 MiB
    resident and the six appliances at 2 GiB; with every mapping on fault the nodes skipped
    cycles twice as often (9 of 9 pairs of `eplcell bench segment`), with only the old ones as
    often as before (docs/BENCHMARKS.md, "Memory"). Kernels before 4.4 lack MCL_ONFAULT
    (EINVAL): there, MCL_CURRENT | MCL_FUTURE.
    """
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_ONFAULT) != 0:
            if ctypes.get_errno() != errno.EINVAL:
                return os.strerror(ctypes.get_errno())
            return None if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0 else \
                os.strerror(ctypes.get_errno())
        # MCL_FUTURE alone leaves the mappings of the first call as they are
        return None if libc.mlockall(MCL_FUTURE) == 0 else os.strerror(ctypes.get_errno())
    except OSError as exc:
        return str(exc)


def apply_realtime(priority: int = CN_PRIORITY, cpu: int | None = None) -> RtReport:
    """What Linux real-time practice does, where permitted: SCHED_FIFO, mlockall, CPU
    affinity, /dev/cpu_dma_latency held at 0 (no deep C-states) while the process runs, and
    no transparent huge pages (disable_transparent_hugepages)."""
    global _dma_latency_fd
    rep = RtReport()
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        rep.applied.append(f"SCHED_FIFO {priority}")
    except (PermissionError, OSError) as exc:
        rep.refused.append(f"SCHED_FIFO ({exc.strerror or exc})")
    refused = lock_memory()
    if refused is None:
        rep.applied.append("mlockall")
    else:
        rep.refused.append(f"mlockall ({refused})")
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
    if disable_transparent_hugepages():
        rep.applied.append("no THP")
    return rep
