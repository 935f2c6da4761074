"""Histograms of SoC jitter and PReq→PRes response time (matplotlib, Agg: no display needed)."""
from __future__ import annotations

from pathlib import Path

from epltools.analysis.report import LatencyReport
from epl.constants import node_name


def plot(report: LatencyReport, path: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = report.cycles
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
    cyc = "?" if c.cycle_us is None else f"{c.cycle_us:.0f}"
    ax1.set_title(f"SoC jitter, cycle {cyc} µs ({c.cycles} cycles, {c.skipped_cycles} skipped)")
    if c.jitter_samples.size:
        ax1.hist(c.jitter_samples, bins=100, alpha=0.7, label="|period − cycle|")
    if c.start_dev_samples.size:
        ax1.hist(c.start_dev_samples, bins=100, alpha=0.5, label="|SoC start − grid|")
    ax1.set_xlabel("µs")
    ax1.set_ylabel("SoC periods / SoC frames")
    ax1.set_yscale("log")
    ax1.legend()

    ax2.set_title("PReq → PRes response time per CN")
    for n, r in report.nodes.items():
        if r.samples_us.size:
            ax2.hist(r.samples_us, bins=100, histtype="step", linewidth=1.5,
                     label=f"{node_name(n)} (p99 {r.pres_latency.p99:.1f} µs, "
                           f"{r.missed_pres} missed)")
    ax2.set_xlabel("µs")
    ax2.set_ylabel("PRes frames")
    ax2.set_yscale("log")
    if ax2.get_legend_handles_labels()[0]:
        ax2.legend()
    fig.suptitle(Path(report.path).name)
    fig.savefig(path, dpi=100)
    plt.close(fig)
