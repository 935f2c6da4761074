"""Start, watch and stop the cell's processes: what `eplcell up` does.

Each appliance is its own process, started with the same entry point compose uses
(`python -m appliances.<name>`). With root, every POWERLINK node runs in its own network
namespace on a veth bridge (:class:`epltools.netns.Segment`) and frames are raw Ethernet; without
root the nodes talk POWERLINK/UDP on loopback. The run folder holds each appliance's log and
status file, the topology actually used, and the outputs.
"""
from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from epl.clock import mono_ns

from eplcell import sandbox
from eplcell.preflight import check_ports, ports_needed
from eplcell.run_folder import RunFolder, alive, child_env, read_json, set_autogroup_nice
from eplcell.topology import (APPLIANCES, POWERLINK, START_ORDER, CellOptions, NodeSettings,
                              argv, as_dict, settings)

#: CPU share per appliance (nice). In the real cell every device has its own processor; on
#: one machine the world (the plant: it must keep real time, or every sensor stamp ages) and
#: the POWERLINK nodes get the larger share, the vision PC (a PC that falls behind drops
#: frames, as a real one would) the normal one. (`--rt` goes further: SCHED_FIFO for the
#: nodes.) Negative values need root; without it the same differences are kept from 0 up
#: (nodes and plant 0, vision PC +10): at all 0, the vision PC's 20 % of a core came out of the
#: nodes' share and a user's cell dropped its CNs at 2 ms (docs/BENCHMARKS.md, without root).
NICENESS: dict[str, int] = {"mn_panel": -10, "cn_camera": -10, "cn_drive": -10, "cn_io": -10,
                            "plant": -10, "vision_pc": 0}
#: the self-score recorder: a measurement, never ahead of what it measures
SCORER_NICE = 10
#: how long the scorer may take to write its score after SIGTERM: an hour of 1 kHz truth
#: (~200 MB) takes about a second; beyond this it is taken as hung
SCORER_STOP_S = 60.0


def _stop_scorer(proc: subprocess.Popen, timeout_s: float = SCORER_STOP_S) -> bool:
    """SIGTERM, and the time to write the score; True if it stopped. One that did not is
    asked for its threads' stacks (eplcell.scorer.STACKS_SIGNAL, into scorer.log), then
    killed."""
    from eplcell.scorer import STACKS_SIGNAL

    try:
        os.killpg(proc.pid, 15)
        proc.wait(timeout_s)
        return True
    except ProcessLookupError:
        return True
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, STACKS_SIGNAL)
            time.sleep(0.5)
        proc.kill()
        proc.wait(5)
        return False


def niceness(name: str, privileged: bool) -> int:
    """The nice value an appliance starts with (see NICENESS)."""
    nice = NICENESS.get(name, 0)
    return nice if privileged else nice - min(NICENESS.values())


@dataclass
class Topology:
    transport: str
    run_dir: str
    cycle_us: int
    nodes: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: the segment's bridge namespace (raw only): where `eplcell fault` impairs a node's port
    bridge_netns: str | None = None

    def write(self) -> None:
        RunFolder(self.run_dir).write_topology(asdict(self))


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen
    log_path: Path
    status_path: Path

    def status(self) -> dict | None:
        return read_json(self.status_path)

    def log_tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return "(no log)"


def can_use_netns() -> str | None:
    """None when namespaces can be used, else why not."""
    if os.geteuid() != 0:
        return "not running as root"
    from epltools.netns import netns_unavailable_reason

    return netns_unavailable_reason()


class CaptureThread(threading.Thread):
    """Writes every frame of the segment, with its kernel timestamp, to a pcap file."""

    def __init__(self, capture: Any, path: str) -> None:
        super().__init__(daemon=True, name="capture")
        from epltools.pcap import PcapWriter

        self._cap = capture
        self._f = open(path, "wb")
        self._w = PcapWriter(self._f)
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.is_set():
            rec = self._cap.recv(0.1)
            while rec is not None:
                self._w.write(rec.t_ns, rec.data)
                rec = self._cap.recv(0)
        self._f.flush()

    @property
    def frames(self) -> int:
        return self._w.count

    def stop(self) -> int:
        """Stop, close the file; the frames the capture lost (its ring overflowed)."""
        self._halt.set()
        self.join(2)
        self._cap.close()
        self._f.close()
        return self._cap.lost()


class Cell:
    """The running cell: its segment (or loopback), processes and capture."""

    def __init__(self, run_dir: str, transport: str, cycle_us: int = 1000, *,
                 rt: bool = False, capture: str | None = None,
                 extra_args: dict[str, list[str]] | None = None,
                 appliances: tuple[str, ...] = POWERLINK,
                 options: CellOptions | None = None,
                 stand_ins: dict[str, list[str]] | None = None) -> None:
        """``extra_args``: more options for an appliance's command line; ``stand_ins``: a
        whole command line run in an appliance's place (a test's own MN, say), with the
        appliance's namespace, log, pid and status file."""
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.folder = RunFolder(self.run_dir)
        self.transport = transport
        self.options = options or CellOptions()
        self.options.cycle_us = cycle_us
        self.options.rt = self.options.rt or rt
        self.cycle_us = cycle_us
        self.capture_path = capture
        self.extra = extra_args or {}
        self.stand_ins = stand_ins or {}
        unknown = set(appliances) - set(APPLIANCES)
        if unknown:
            raise ValueError(f"unknown appliances: {', '.join(sorted(unknown))}")
        self.appliances = tuple(n for n in START_ORDER if n in appliances)
        self.procs: dict[str, Proc] = {}
        self.segment: Any = None
        self.capture: CaptureThread | None = None
        self.settings: dict[str, NodeSettings] = {}
        self._stopping = False
        self.warmup_s = 0.0
        self._scorer: subprocess.Popen | None = None
        #: the scorer did not stop within SCORER_STOP_S of SIGTERM: killed, no score written
        self.scorer_hung = False
        self._cpu0: dict[str, float] = {}
        self._cpu0_t = time.monotonic()
        #: CPU per appliance over the run, sampled as the cell stops
        self.final_cpu: dict[str, float] = {}
        self.topology = Topology(transport, str(self.run_dir), cycle_us)
        self.started_mono = 0
        self.removed_stale: list[str] = []
        #: the HMI on the host's loopback (eplcell.hmi_forward), while the panel runs
        self.hmi: Any = None

    def __enter__(self) -> "Cell":
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _argv(self, name: str) -> list[str]:
        if name in self.stand_ins:
            return list(self.stand_ins[name])
        return argv(self.settings[name], self.options, self.run_dir) + self.extra.get(name, [])

    @property
    def control_path(self) -> Path:
        """The MN's control socket (`eplcell sdo` talks to it)."""
        return self.folder.control_socket

    def start(self) -> None:
        from epl.runtime.realtime import disable_transparent_hugepages

        # inherited by every process the cell starts (the vision PC and the scorer too, which
        # do not set it themselves): a khugepaged pass over any of them stalls a node's core
        disable_transparent_hugepages()
        if not sandbox.inside():  # inside, the outer `eplcell up` did it (its hmi.sock is live)
            self.folder.begin()
        if self.transport == "raw":
            from epltools.netns import DEFAULT_PREFIX, Segment, cleanup_stale

            nodes = tuple(APPLIANCES[a] for a in self.appliances if APPLIANCES[a] is not None)
            # foreign CNs (`eplcell up --cns`): a host on the segment each, for the user's device
            nodes += tuple(n for n in self.options.foreign_nodes() if n not in nodes)
            hosts = tuple(a for a in self.appliances if APPLIANCES[a] is None)
            #: namespaces a killed run left behind (and what ran in them), removed now
            self.removed_stale = cleanup_stale(DEFAULT_PREFIX)
            self.segment = Segment(nodes, hosts).open()
            self.topology.bridge_netns = self.segment.bridge_netns
            if self.capture_path:
                self.capture = CaptureThread(self.segment.capture(), self.capture_path)
        elif self.capture_path:
            raise RuntimeError("--capture records the raw segment and needs root; over "
                               "UDP use: tshark -i lo -f 'udp port 3819' -w FILE.pcap")
        self.options.hmi_forwarded = ("mn_panel" in self.appliances and "mn_panel" not in
                                      self.stand_ins and self.options.hmi_port is not None)
        self.settings = settings(self.appliances, self.transport, self.segment, self.options)
        check_ports(ports_needed(self.settings))
        self.topology.nodes = as_dict(self.settings)
        self.topology.write()
        self.folder.link_current()
        if {"plant", "cn_camera"} & set(self.appliances):
            # compile the numba kernels into their caches first (a cold compile inside the
            # camera CN would stall its boot-up); a child process, so this one stays light
            t0 = time.monotonic()
            subprocess.run([sys.executable, "-m", "eplcell.warmup"], check=False,
                           stdout=subprocess.DEVNULL, env=child_env())
            self.warmup_s = time.monotonic() - t0
        if self.capture:
            self.capture.start()
        # in a sandbox (eplcell.sandbox) the outer process forwards: it is on the host
        if self.options.hmi_forwarded and not os.environ.get(sandbox.HMI_URL_ENV):
            from eplcell.hmi_forward import HmiForwarder

            self.hmi = HmiForwarder(self.folder.hmi_socket, port=self.options.hmi_port).start()
        for name in self.appliances:
            self.spawn(name)
        self.started_mono = mono_ns()
        if "plant" in self.appliances and self.options.score:
            self._start_scorer()
        self._cpu0 = self._cpu_times()
        self._cpu0_t = time.monotonic()
        if self.options.operator_ack and {"mn_panel", "cn_io"} <= set(self.appliances):
            self._operator = threading.Thread(target=self._acknowledge_safety, daemon=True,
                                              name="operator")
            self._operator.start()

    def _acknowledge_safety(self) -> None:
        from eplcell.operator import acknowledge_safety

        acknowledge_safety(self.statuses, lambda: (self.folder.app_status("cn_io") or {}).get(
            "relay"), str(self.control_path), lambda: self._stopping)

    def _start_scorer(self) -> None:
        """The self-score recorder beside the plant (in its namespace, where zenoh reaches)."""
        ep = self.settings["plant"].zenoh_listen[0]
        cmd = [sys.executable, "-m", "eplcell.scorer", "--connect", ep,
               "--run-dir", str(self.run_dir)]
        self._scorer, _ = self._popen("plant", cmd, self.run_dir / "scorer.log", SCORER_NICE)

    def _popen(self, host: str | int, cmd: list[str], log_path: Path,
               nice: int) -> tuple[subprocess.Popen, list[str]]:
        """``cmd`` in a session of its own, on the segment's ``host`` (raw) or on this host
        (udp), its output appended to ``log_path``, at ``nice`` (the process's and its
        session's autogroup's: set_autogroup_nice); the process and the command it ran."""
        if nice:
            cmd = ["nice", "-n", str(nice), *cmd]
        with open(log_path, "ab") as logf:
            if self.segment is not None:
                p = self.segment.popen(host, cmd, stdout=logf, stderr=subprocess.STDOUT,
                                       env=child_env())
            else:
                p = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT,
                                     env=child_env(), start_new_session=True)
        if nice:
            set_autogroup_nice(p.pid, nice)
        return p, cmd

    def _cpu_times(self) -> dict[str, float]:
        import psutil

        out = {}
        for name, p in self.procs.items():
            try:
                root = psutil.Process(p.popen.pid)
                tree = [root, *root.children(recursive=True)]
                out[name] = sum(q.cpu_times().user + q.cpu_times().system for q in tree)
            except psutil.Error:
                pass
        return out

    def cpu_percent(self) -> dict[str, float]:
        """Each appliance's CPU (% of one core) since the cell started."""
        now = self._cpu_times()
        wall = max(1e-6, time.monotonic() - self._cpu0_t)
        return {n: 100 * (now[n] - self._cpu0.get(n, 0.0)) / wall for n in now}

    def spawn(self, name: str) -> Proc:
        """Start (or start again) one appliance; its log is appended to."""
        log_path = self.folder.log(name)
        nid = APPLIANCES[name]
        host = nid if nid is not None else name
        privileged = os.geteuid() == 0 and not sandbox.inside()
        nice = niceness(name, privileged)
        p, cmd = self._popen(host, self._argv(name), log_path, nice)
        self.procs[name] = Proc(name, p, log_path, self.folder.status_file(name))
        netns = self.segment.netns_name(host) if self.segment else None
        self.folder.started(name, cmd, netns, p.pid, nice)
        return self.procs[name]

    def kill(self, name: str, sig: int = 9) -> None:
        """Kill one appliance's process group (a crashed device)."""
        p = self.procs[name].popen
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:
            pass
        p.wait(5)

    def failed(self) -> list[Proc]:
        """Appliances that died by themselves: not those `eplcell fault` took down on purpose
        (a down marker) or started again (a live pid in ``<name>.pid``)."""
        return [p for name, p in self.procs.items()
                if p.popen.poll() is not None and not self.folder.is_down(name)
                and self.folder.restarted_elsewhere(name, p.popen.pid) is None]

    def statuses(self) -> dict[str, dict | None]:
        return {n: p.status() for n, p in self.procs.items()}

    def status_line(self) -> str:
        st = self.statuses()
        parts = []
        for name in self.appliances:
            s = st.get(name)
            # the hosts (plant, vision PC) have no NMT state: "running" while alive
            p = self.procs.get(name)
            alive = p is not None and p.popen.poll() is None
            state = (s.get("state") if s else None) or ("running" if alive else "-")
            parts.append(f"{name}={state}")
        mn = st.get("mn_panel")
        if mn:
            c = mn["counters"]
            lat = " ".join(f"{n}:{v['pres_latency_us']['p50']:.0f}us"
                           for n, v in mn.get("cns", {}).items())
            parts.append(f"cycles={c['cycles']} skipped={c['cycles_skipped']} PRes p50 {lat}")
        try:
            live = read_json(self.run_dir / "score.live.json") or {}
            parts.append(f"tracking error {live['error_rms_mm']:.0f} mm RMS (last "
                         f"{live['window_s']:.0f} s)")
        except KeyError:
            pass
        return " ".join(parts)

    def watch(self, duration: float | None, stop: Callable[[], bool],
              line: Callable[[str], None] | None = None, period_s: float = 0.5) -> list[Proc]:
        """Run until ``duration`` s have passed or ``stop()``; ``line`` gets the live status
        line every ``period_s``. Returns the appliances that died by themselves (empty: the run
        went its course); Ctrl-C ends it like ``stop``."""
        end = time.monotonic() + duration if duration else None
        last = 0.0
        try:
            while not stop() and (end is None or time.monotonic() < end):
                dead = self.failed()
                if dead:
                    return dead
                if line is not None and time.monotonic() - last > period_s:
                    last = time.monotonic()
                    line(self.status_line())
                time.sleep(0.1)
        except KeyboardInterrupt:
            pass
        return []

    def _respawned(self) -> list[int]:
        """Process groups started again from outside (by `eplcell fault`), still running."""
        pids = (self.folder.restarted_elsewhere(n, p.popen.pid) for n, p in self.procs.items())
        return [pid for pid in pids if pid is not None]

    def stop(self) -> None:
        """Stop everything; the processes and the segment go even when the figures taken on
        the way (CPU, the score, the fault clean-up) fail or are interrupted."""
        self._stopping = True
        try:
            self._stop_outputs()
        finally:
            self._stop_processes()

    def _stop_outputs(self) -> None:
        if self.procs and not self.final_cpu:
            self.final_cpu = self.cpu_percent()
        if self._scorer is not None:  # first: it writes the score as it stops
            self.scorer_hung = not _stop_scorer(self._scorer)
            self._scorer = None
        try:  # undo injected faults first (stopped processes, diverted links)
            from eplcell.faults import clear_run

            clear_run(self.run_dir, reason="cell stopped")
        except Exception:  # never let a fault clean-up keep the cell from stopping
            pass

    def _stop_processes(self) -> None:
        if self._scorer is not None:  # its orderly stop did not happen
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self._scorer.pid, 9)
            self._scorer = None
        for pid in self._respawned():
            for sig in (15, 9):
                try:
                    os.killpg(pid, sig)
                except ProcessLookupError:
                    break
                end = time.monotonic() + 3
                while alive(pid) and time.monotonic() < end:
                    time.sleep(0.05)
                if not alive(pid):
                    break
        for p in self.procs.values():
            if p.popen.poll() is None:
                try:
                    os.killpg(p.popen.pid, 15)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + 5
        for p in self.procs.values():
            try:
                p.popen.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.popen.pid, 9)
                except ProcessLookupError:
                    pass
                p.popen.wait(2)
        if self.hmi is not None:
            self.hmi.stop()
            self.hmi = None
        if self.capture:
            lost = self.capture.stop()
            self.capture = None
            if lost:  # else whole cycles missing from the file read as the cell's
                print(f"eplcell: the capture lost {lost} frames (its ring overflowed): cycles "
                      f"missing from {self.capture_path} are the capture's, not the cell's",
                      file=sys.stderr)
        if self.segment is not None:
            self.segment.close()
            self.segment = None
