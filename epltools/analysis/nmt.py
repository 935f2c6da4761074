"""NMT state timeline per node: every change of the NMTStatus a node reports.

A node's state is what it says about itself: a CN in its PRes and in its IdentResponse /
StatusResponse, the MN in its SoA (DS 301 §4.6.1.1.4-5, §7.3.3). A transition is an observation
whose state differs from that node's previous one. The NMT commands the MN sends are listed
beside the states (a command is a cause, not a state); a plain command to the broadcast address
applies to every CN seen in the capture.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from epltools.analysis.table import PREQ, SOURCE_NAMES, FrameTable, NmtCommandSeen, status_source
from epl.constants import NMTState, NodeId

_STATE_NAMES = {int(s): s.name for s in NMTState}


def state_name(code: int) -> str:
    return _STATE_NAMES.get(int(code), f"0x{int(code):02X}")


@dataclass(frozen=True, slots=True)
class Transition:
    t_ns: int
    state: str  # NMTState name, or 0xNN for a code DS 301 does not define
    source: str  # the frame type that showed it


@dataclass(frozen=True, slots=True)
class NodeTimeline:
    node: int
    transitions: tuple[Transition, ...]
    final_state: str | None
    commands: tuple[tuple[int, str], ...]  # (t_ns, NMTCommandId name)


def timelines(tb: FrameTable) -> dict[int, NodeTimeline]:
    srcs = status_source(tb)
    obs = np.flatnonzero(srcs >= 0)
    node, st, t = tb.src[obs], tb.status[obs], tb.t[obs]
    order = np.lexsort((obs, node))  # by node, then time order (the table is time-ordered)
    node, st, t, kind = node[order], st[order], t[order], srcs[obs][order]
    change = np.ones(len(node), dtype=bool)
    change[1:] = (node[1:] != node[:-1]) | (st[1:] != st[:-1])
    last = np.ones(len(node), dtype=bool)
    last[:-1] = node[1:] != node[:-1]

    trans: dict[int, list[Transition]] = {}
    for i in np.flatnonzero(change).tolist():
        trans.setdefault(int(node[i]), []).append(
            Transition(int(t[i]), state_name(st[i]), SOURCE_NAMES[kind[i]]))
    final = {int(node[i]): state_name(st[i]) for i in np.flatnonzero(last).tolist()}

    cns = {n for n in trans if n not in (NodeId.MN_DEFAULT, NodeId.BROADCAST)}
    cns |= {int(n) for n in np.unique(tb.dst[tb.mt == PREQ]).tolist()}
    cmds: dict[int, list[tuple[int, str]]] = {}
    for c in tb.commands:
        for target in _expand(c, cns):
            cmds.setdefault(target, []).append((c.t_ns, c.command))

    out = {}
    for n in sorted(set(trans) | set(cmds)):
        out[n] = NodeTimeline(n, tuple(trans.get(n, ())), final.get(n), tuple(cmds.get(n, ())))
    return out


def _expand(c: NmtCommandSeen, cns: set[int]) -> tuple[int, ...]:
    if c.targets == (int(NodeId.BROADCAST),):
        return tuple(sorted(cns))
    return c.targets
