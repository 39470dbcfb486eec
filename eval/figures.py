"""Figures 1-4 from the results dict; each function returns a matplotlib Figure and never saves it."""

from __future__ import annotations

import math

import numpy as np

from .report import PAPER_TABLE_II


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # headless; figures are only ever written to files
    import matplotlib.pyplot as plt

    return plt


def _value(x) -> float:
    return math.nan if x is None else float(x)


def _first_level(results: dict) -> str:
    return results["noise_levels"][0]["name"]


def fig_recall_by_modality(results: dict):
    """Fig. 1: false-success recall of each detector per dataset, with intervals and the paper's values.

    Args:
        results: The evaluation results dict.

    Returns:
        The Figure.
    """
    plt = _pyplot()
    entries = [e for e in results["per_task"] if e["noise"] == _first_level(results)]
    datasets = list(dict.fromkeys(e["dataset"] for e in entries))
    detectors = list(dict.fromkeys(e["detector"] for e in entries))
    fig, ax = plt.subplots(figsize=(max(6, 1.6 * len(datasets) * len(detectors) / 2), 4))
    width = 0.8 / max(1, len(detectors))
    for j, det in enumerate(detectors):
        x, y, err = [], [], [[], []]
        for i, ds in enumerate(datasets):
            e = next((e for e in entries if e["dataset"] == ds and e["detector"] == det), None)
            if e is None:
                continue
            m = e["aggregated"]["fs_recall"]
            v, lo, hi = _value(m["point"]), _value(m["ci_low"]), _value(m["ci_high"])
            x.append(i + (j - (len(detectors) - 1) / 2) * width)
            y.append(v)
            err[0].append(0 if math.isnan(lo) else v - lo)
            err[1].append(0 if math.isnan(hi) else hi - v)
            paper = PAPER_TABLE_II.get((e["task"], det))
            if paper and not e["slip"]:
                ax.plot(
                    x[-1],
                    paper["fs_recall"],
                    "k_",
                    markersize=14,
                    label="paper" if j == 0 and i == 0 else None,
                )
        ax.bar(x, y, width, yerr=err, capsize=3, label=det)
    ax.set_xticks(range(len(datasets)), datasets)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("false-success recall")
    ax.set_title("False-success recall by sensing modality (test split)")
    ax.legend(fontsize=8, ncol=3)
    fig.tight_layout()
    return fig


def fig_d_per_window(results: dict):
    """Fig. 2: |Cohen's d| of the window feature per 100-step window, one line per dataset."""
    plt = _pyplot()
    level = _first_level(results)
    fig, ax = plt.subplots(figsize=(6, 4))
    for d in results["datasets"]:
        rows = d["diagnostics"][level]["per_window"]
        ax.plot([r["window"] for r in rows], [abs(_value(r["d"])) for r in rows], "o-", label=d["name"])
    ax.set_xlabel("window (steps)")
    ax.set_ylabel("|Cohen's d|, true vs false successes")
    ax.set_title("Per-window separability")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def fig_d_per_joint(results: dict):
    """Fig. 3: |Cohen's d| of each arm joint's RMS velocity, grouped bars per dataset."""
    plt = _pyplot()
    level = _first_level(results)
    fig, ax = plt.subplots(figsize=(10, 4))
    n = max(1, len(results["datasets"]))
    for k, d in enumerate(results["datasets"]):
        rows = d["diagnostics"][level]["per_joint"]
        x = np.arange(len(rows)) + (k - (n - 1) / 2) * 0.8 / n
        ax.bar(x, [abs(_value(r["d"])) for r in rows], 0.8 / n, label=d["name"])
        ax.set_xticks(range(len(rows)), [r["joint"] for r in rows], rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("|Cohen's d| of RMS velocity")
    ax.set_title("Per-joint separability")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def fig_recall_vs_noise(results: dict):
    """Fig. 4: false-success recall against the sensor-noise level, one panel per dataset."""
    plt = _pyplot()
    levels = [lv["name"] for lv in results["noise_levels"]]
    datasets = [d["name"] for d in results["datasets"]]
    fig, axes = plt.subplots(1, len(datasets), figsize=(4.5 * len(datasets), 4), squeeze=False, sharey=True)
    for ax, ds in zip(axes[0], datasets, strict=True):
        for det in results["detectors"]:
            rows = {
                e["noise"]: e["aggregated"]["fs_recall"]
                for e in results["per_task"]
                if e["dataset"] == ds and e["detector"] == det
            }
            if not rows:
                continue
            y = np.array([_value(rows[lv]["point"]) for lv in levels])
            lo = np.array([_value(rows[lv]["ci_low"]) for lv in levels])
            hi = np.array([_value(rows[lv]["ci_high"]) for lv in levels])
            (line,) = ax.plot(levels, y, "o-", label=det)
            ax.fill_between(levels, lo, hi, color=line.get_color(), alpha=0.15)
        ax.set_title(ds)
        ax.set_xlabel("noise level (velocity sigma, rad/s)")
        ax.set_ylim(0, 1.05)
    axes[0][0].set_ylabel("false-success recall")
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    return fig


# Output file name -> figure function, in report order.
FIGURES = {
    "fig1_recall_by_modality.png": fig_recall_by_modality,
    "fig2_d_per_window.png": fig_d_per_window,
    "fig3_d_per_joint.png": fig_d_per_joint,
    "fig4_recall_vs_noise.png": fig_recall_vs_noise,
}
