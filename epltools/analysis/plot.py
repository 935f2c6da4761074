"""Histograms of SoC jitter, SoC start against the grid and PReq→PRes response time
(matplotlib, Agg: no display needed)."""
from __future__ import annotations

from pathlib import Path

from epltools.analysis.report import LatencyReport
from epl.constants import node_name


def plot(report: LatencyReport, path: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = report.cycles
    # the period's jitter and the starts' distance from the grid differ by orders of
    # magnitude when the host stalls: each its own panel, or one squeezes the other flat
    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(16, 4.5), constrained_layout=True)
    cyc = "?" if c.cycle_us is None else f"{c.cycle_us:.0f}"
    ax1.set_title(f"SoC period jitter, cycle {cyc} µs\n({c.cycles} cycles, "
                  f"{c.skipped_cycles} skipped)")
    _hist(ax1, c.jitter_samples, "|period − cycle| (µs)", "SoC periods")
    ax2.set_title("SoC start against the grid")
    _hist(ax2, c.start_dev_samples, "|SoC start − grid| (µs)", "SoC frames")
    ax3.set_title("PReq → PRes response time per CN")
    for n, r in report.nodes.items():
        if r.samples_us.size:
            ax3.hist(r.samples_us, bins=100, histtype="step", linewidth=1.5,
                     label=f"{node_name(n)} (p99 {r.pres_latency.p99:.1f} µs, "
                           f"{r.missed_pres} missed)")
    ax3.set_xlabel("µs")
    ax3.set_ylabel("PRes frames")
    if ax3.get_legend_handles_labels()[0]:
        ax3.set_yscale("log")
        ax3.legend()
    else:
        _no_data(ax3, "no PRes answered a PReq")
    fig.suptitle(Path(report.path).name)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _hist(ax, samples, xlabel: str, ylabel: str) -> None:
    if samples.size:
        ax.hist(samples, bins=100)
        ax.set_yscale("log")
    else:
        _no_data(ax, "no samples")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)


def _no_data(ax, why: str) -> None:
    """An empty panel says why, rather than showing bare axes."""
    ax.text(0.5, 0.5, why, ha="center", va="center", transform=ax.transAxes, color="0.4")
