"""The cell a fault acts on, as its run folder describes it (``topology.json``, pid files)."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from eplcell.faults.errors import FaultError
from eplcell.run_folder import RunFolder, RunFolderError


@dataclass(frozen=True)
class NodeRef:
    name: str
    node_id: int | None  # None: an IP host of the cell (plant, vision PC), no POWERLINK node
    netns: str | None  # None over UDP
    port: str | None  # its bridge port in the bridge namespace (raw only)


@dataclass(frozen=True)
class RunCell:
    run_dir: Path
    transport: str
    cycle_us: int
    nodes: dict[str, NodeRef]
    bridge_netns: str | None

    @classmethod
    def load(cls, run_dir: str | os.PathLike) -> RunCell:
        run = Path(run_dir)
        try:
            topo = RunFolder(run).topology()
        except RunFolderError as exc:
            raise FaultError(str(exc)) from None
        nodes = {}
        for name, n in topo.get("nodes", {}).items():
            nid = None if n.get("node_id") is None else int(n["node_id"])
            ns = n.get("netns")
            # bridge ports are named after the namespace's suffix: n<N> for a node, h<i> for
            # a host (epltools.netns.Segment)
            nodes[name] = NodeRef(name, nid, ns, ns.rsplit("-", 1)[1] if ns else None)
        bridge = topo.get("bridge_netns")
        if bridge is None and topo.get("transport") == "raw" and nodes:
            any_ns = next(iter(nodes.values())).netns or ""  # every node has the run id
            bridge = any_ns.rsplit("-", 1)[0] + "-br"  # Segment naming: <run_id>-n<N>, -br
        return cls(run.resolve(), topo.get("transport", "udp"), int(topo.get("cycle_us", 1000)),
                   nodes, bridge)

    def node(self, key: str | int) -> NodeRef:
        """A node by appliance name (``cn_drive``) or node ID (``2``)."""
        text = str(key).strip()
        if text in self.nodes:
            return self.nodes[text]
        if text.isdigit():
            for ref in self.nodes.values():
                if ref.node_id == int(text):
                    return ref
        known = ", ".join(f"{n} ({r.node_id})" for n, r in self.nodes.items())
        raise FaultError(f"no node {text!r} in this cell; nodes: {known}")

    def pid(self, name: str) -> int:
        pid = RunFolder(self.run_dir).read_pid(name)
        if pid is None:
            raise FaultError(f"{name}: no {name}.pid in {self.run_dir} (cell started by an "
                             "older eplcell?)")
        return pid

    @property
    def fault_netns_prefix(self) -> str:
        return (self.bridge_netns or "eplcell-0-0-br").rsplit("-", 1)[0]

