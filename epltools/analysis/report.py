"""The latency report: one object built from a capture, shown as JSON or as a table."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from epltools.analysis import capture as cap_mod
from epltools.analysis import link, table
from epltools.analysis.cycles import CycleFigures, cycle_figures, poll_figures
from epltools.analysis.nmt import NodeTimeline, timelines
from epltools.analysis.stats import Summary
from epl.constants import MessageType, NodeId, ServiceId, node_name


class NoPowerlinkError(ValueError):
    """A readable capture with no POWERLINK frame in it."""


@dataclass(frozen=True, slots=True)
class NodeReport:
    node: int
    polls: int
    missed_pres: int
    unsolicited_pres: int
    pres_latency: Summary
    final_state: str | None
    timeline: NodeTimeline | None
    samples_us: np.ndarray  # PReq→PRes, for the plot


@dataclass(frozen=True, slots=True)
class LatencyReport:
    path: str
    format: str
    linktypes: tuple[int, ...]
    records: int
    powerlink_frames: int  # decoded
    other_frames: dict[str, int]
    undecodable_frames: dict[str, int]
    truncated_records: int
    frames_by_type: dict[str, int]
    asnd_by_service: dict[str, int]
    start_ns: int
    duration_s: float
    cycles: CycleFigures
    nodes: dict[int, NodeReport]
    #: POWERLINK/UDP datagrams that repeat a multicast frame to further members, counted once
    udp_copies: int = 0

    # ---------------------------------------------------------------------------------------
    def to_json(self) -> dict:
        c = self.cycles
        return {
            "file": self.path,
            "format": self.format,
            "linktypes": list(self.linktypes),
            "records": self.records,
            "powerlink_frames": self.powerlink_frames,
            "other_frames": self.other_frames,
            "undecodable_frames": self.undecodable_frames,
            "truncated_records": self.truncated_records,
            "udp_copies": self.udp_copies,
            "frames_by_type": self.frames_by_type,
            "asnd_by_service": self.asnd_by_service,
            "start_ns": self.start_ns,
            "duration_s": self.duration_s,
            "cycle_us": c.cycle_us,
            "cycle_source": c.cycle_source,
            "cycles": c.cycles,
            "skipped_cycles": c.skipped_cycles,
            "skip_gaps": c.skip_gaps,
            "soc_period_us": c.soc_period.to_json(),
            "jitter_us": c.jitter.to_json(),
            "soc_start_deviation_us": c.start_deviation.to_json(),
            "grid_period_us": c.grid_period_us,
            "isochronous_us": c.isochronous.to_json(),
            "asynchronous_us": c.asynchronous.to_json(),
            "soa_to_asnd_us": c.soa_to_asnd.to_json(),
            "async_phases_with_asnd": c.async_phases_with_asnd,
            "nodes": {str(n): {
                "name": node_name(n),
                "polls": r.polls,
                "missed_pres": r.missed_pres,
                "unsolicited_pres": r.unsolicited_pres,
                "pres_latency_us": r.pres_latency.to_json(),
                "final_state": r.final_state,
            } for n, r in self.nodes.items()},
            "nmt_timeline": {str(n): [
                {"t_s": self._rel(x.t_ns), "state": x.state, "source": x.source}
                for x in r.timeline.transitions] for n, r in self.nodes.items() if r.timeline},
            "nmt_commands": {str(n): [
                {"t_s": self._rel(t), "command": name} for t, name in r.timeline.commands]
                for n, r in self.nodes.items() if r.timeline and r.timeline.commands},
        }

    def _rel(self, t_ns: int) -> float:
        return round((t_ns - self.start_ns) * 1e-9, 9)

    # ---------------------------------------------------------------------------------------
    def render(self, max_transitions: int = 12) -> str:
        c = self.cycles
        out = []
        other = sum(self.other_frames.values())
        out.append(f"{self.path}: {self.format}, {self.records} records, "
                   f"{self.powerlink_frames} POWERLINK frames, {other} other, "
                   f"{sum(self.undecodable_frames.values())} undecodable, "
                   f"{self.duration_s:.3f} s")
        types = ", ".join(f"{k} {v}" for k, v in self.frames_by_type.items()) or "none valid"
        out.append(f"frames: {types}")
        cyc = "-" if c.cycle_us is None else f"{c.cycle_us:.3f} µs ({c.cycle_source})"
        grid = "" if c.grid_period_us is None else f", grid period {c.grid_period_us:.3f} µs"
        out.append(f"cycle: {cyc}, {c.cycles} cycles, {c.skipped_cycles} skipped "
                   f"in {c.skip_gaps} gaps{grid}")
        out.append("")
        rows = [("SoC period", c.soc_period), ("SoC jitter |P−cycle|", c.jitter),
                ("SoC start vs grid", c.start_deviation),
                ("isochronous SoC→SoA", c.isochronous),
                ("asynchronous SoA→SoC", c.asynchronous), ("SoA→ASnd", c.soa_to_asnd)]
        out += _table(["figure (µs)", "n", "p50", "p99", "max", "mean"],
                      [[name, str(s.n), *_fmt(s)] for name, s in rows])
        out.append("")
        nrows = []
        for n, r in self.nodes.items():
            nrows.append([str(n), node_name(n), str(r.polls), str(r.missed_pres),
                          str(r.unsolicited_pres), *_fmt(r.pres_latency),
                          r.final_state or "-"])
        out += _table(["node", "name", "PReq", "missed", "unsolicited",
                       "PRes p50 µs", "p99", "max", "mean", "final state"], nrows,
                      left=frozenset({0, 1, 9}))
        if self.asnd_by_service:
            out.append("")
            out.append("ASnd by service: " + ", ".join(
                f"{k} {v}" for k, v in self.asnd_by_service.items()))
        if self.undecodable_frames:
            out.append("undecodable (DecodeError field): " + ", ".join(
                f"{k} {v}" for k, v in self.undecodable_frames.items()))
        if self.other_frames:
            out.append("not POWERLINK: " + ", ".join(
                f"{k} {v}" for k, v in self.other_frames.items()))
        if self.truncated_records:
            out.append(f"truncated/malformed records dropped: {self.truncated_records}")
        if self.udp_copies:
            out.append(f"POWERLINK/UDP: {self.udp_copies} datagrams repeated a multicast frame "
                       "to further members (counted once)")
        out.append("")
        out.append("NMT timeline (s from the first frame):")
        for n, r in self.nodes.items():
            tl = r.timeline
            if tl is None:
                continue
            events = sorted([(x.t_ns, x.state) for x in tl.transitions]
                            + [(t, f"<{name}>") for t, name in tl.commands])
            shown = " → ".join(f"{self._rel(t):.6f} {s}" for t, s in events[:max_transitions])
            more = len(events) - max_transitions
            out.append(f"  {node_name(n):>9}: {shown}" + (f" … (+{more})" if more > 0 else ""))
        return "\n".join(out)


def _fmt(s: Summary) -> list[str]:
    return ["-" if v is None else f"{v:.1f}" for v in (s.p50, s.p99, s.max, s.mean)]


def _table(head: list[str], rows: list[list[str]], left: frozenset[int] = frozenset({0})
           ) -> list[str]:
    """Aligned columns: numbers right-aligned, the columns in `left` left-aligned."""
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]

    def line(r: list[str]) -> str:
        return "  ".join(v.ljust(w) if i in left else v.rjust(w)
                         for i, (v, w) in enumerate(zip(r, widths))).rstrip()
    return [line(head), *(line(r) for r in rows)]


_TYPE_NAMES = {int(m): {"SOC": "SoC", "PREQ": "PReq", "PRES": "PRes", "SOA": "SoA",
                        "ASND": "ASnd", "AINV": "AInv"}[m.name] for m in MessageType}
_SERVICE_NAMES = {int(s): s.name for s in ServiceId}


def analyse(path: str | Path, cycle_us: float | None = None) -> LatencyReport:
    """Read a capture and compute every figure of the report.

    Raises OSError / capture.CaptureError for a file that cannot be read as a capture, and
    NoPowerlinkError when it holds no POWERLINK frame (valid or not).
    """
    return analyse_capture(cap_mod.read_capture(path), str(path), cycle_us)


def analyse_capture(cap: cap_mod.Capture, name: str, cycle_us: float | None = None
                    ) -> LatencyReport:
    """:func:`analyse` of a capture already in memory (a file, or a live window), ``name``
    standing for its file."""
    loc = link.locate(cap)
    tb = table.build(cap, loc)
    if len(tb.t) == 0 and not tb.undecodable:
        other = sum(loc.other.values())
        raise NoPowerlinkError(f"no POWERLINK frames in {len(cap)} records "
                               f"({other} other, EtherType 0x88AB or UDP port 3819 expected)")
    cyc = cycle_figures(tb, cycle_us)
    polls = poll_figures(tb)
    tls = timelines(tb)
    mt_vals, mt_counts = np.unique(tb.mt, return_counts=True)
    by_type = {_TYPE_NAMES.get(int(m), f"0x{int(m):02X}"): int(k)
               for m, k in zip(mt_vals, mt_counts)}
    sv = tb.service[tb.service >= 0]
    s_vals, s_counts = np.unique(sv, return_counts=True)
    by_service = {_SERVICE_NAMES.get(int(s), f"0x{int(s):02X}"): int(k)
                  for s, k in zip(s_vals, s_counts)}

    node_ids = set(polls) | set(tls)
    if np.any(tb.mt == table.SOC):
        node_ids.add(int(NodeId.MN_DEFAULT))
    node_ids.discard(int(NodeId.BROADCAST))
    nodes = {}
    for n in sorted(node_ids):
        p, tl = polls.get(n), tls.get(n)
        nodes[n] = NodeReport(
            n, p.polls if p else 0, p.missed if p else 0, p.unsolicited if p else 0,
            p.latency if p else Summary(0), tl.final_state if tl else None, tl,
            p.samples_us if p else np.zeros(0))
    start = int(tb.t[0]) if len(tb.t) else 0
    duration = float(tb.t[-1] - tb.t[0]) * 1e-9 if len(tb.t) else 0.0
    return LatencyReport(
        name, cap.format, tuple(int(x) for x in np.unique(cap.linktype)), len(cap),
        len(tb.t), dict(sorted(loc.other.items())), dict(sorted(tb.undecodable.items())),
        cap.truncated, by_type, by_service, start, duration, cyc, nodes, loc.udp_copies)
