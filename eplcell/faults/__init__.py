"""Faults injected into a running cell, and their record: what `eplcell fault` does.

A fault acts on one node's link or process, found from the run folder (docs/DESIGN.md,
"Faults"). The package, by what each part is:

- :mod:`~eplcell.faults.target`: the cell as its run folder describes it (nodes, namespaces);
- :mod:`~eplcell.faults.kinds`: the kinds (impair, link, stop, kill), how each starts and ends;
- :mod:`~eplcell.faults.registry`: ``faults.log`` and the active faults; inject, end, clear;
- :mod:`~eplcell.faults.relay`: the impairing link relay, a process of its own;
- :mod:`~eplcell.faults.analysis`: each fault lined up with the segment capture;
- :mod:`~eplcell.faults.soak` and :mod:`~eplcell.faults.campaign`: runs made of many samples
  or many faults.
"""
from __future__ import annotations

from eplcell.faults.errors import FaultError
from eplcell.faults.kinds import KINDS, LINK_KINDS, FaultSpec, Impairment, unavailable
from eplcell.faults.registry import (ACTIVE_FILE, FAULTS_LOG, active_faults, clear, clear_run,
                                     end, fault, inject, read_log)
from eplcell.faults.target import NodeRef, RunCell

__all__ = ["ACTIVE_FILE", "FAULTS_LOG", "KINDS", "LINK_KINDS", "FaultError", "FaultSpec",
           "Impairment", "NodeRef", "RunCell", "active_faults", "clear", "clear_run", "end",
           "fault", "inject", "read_log", "unavailable"]
