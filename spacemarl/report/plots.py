"""A report's figure: bars of ours beside the thesis's per cell, or learning curves (figure 3.3)."""
from __future__ import annotations

import csv
import math
from pathlib import Path

from spacemarl.report.carry import MARK
from spacemarl.report.cells import CellResult, _ordered, _split_row, matches, parse_printed
from spacemarl.report.collect import Job
from spacemarl.report.tables import Table
from spacemarl.utils.io import atomic_write


def _save_fig(fig, path: Path) -> None:
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight"))


def plot_bars(table: Table, results: list[CellResult], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    metrics = _ordered(_split_row(r.entry.row)[1] for r in results)
    cols = _ordered(r.entry.column for r in results)
    groups = _ordered(_split_row(r.entry.row)[0] for r in results)
    by = {(r.entry.row, r.entry.column): r for r in results}
    ncol = min(3, len(metrics))
    nrow = math.ceil(len(metrics) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 3.4 * nrow), squeeze=False)
    width = 0.8 / (2 * len(groups))
    for ax, metric in zip(axes.flat, metrics):
        for gi, group in enumerate(groups):
            row = f"{group} | {metric}" if group else metric
            ours, err, thesis, failed = [], [], [], []
            for c in cols:
                r = by.get((row, c))
                ours.append(r.mean if r is not None and r.values else math.nan)
                err.append(0.0 if r is None or math.isnan(r.std) else r.std)
                thesis.append(parse_printed(r.thesis) if r is not None else math.nan)
                failed.append(r.state.upper() if r is not None and r.state in ("failed", "incomplete") else "")
            x = [i + (2 * gi) * width - 0.4 + width / 2 for i in range(len(cols))]
            lab = f"{group} " if group else ""
            ax.bar(x, ours, width, yerr=err, capsize=2, label=f"{lab}ours")
            ax.bar([v + width for v in x], thesis, width, alpha=0.45, hatch="//", label=f"{lab}thesis")
            for xi, f in zip(x, failed):
                if f:
                    ax.text(xi, 0, f, rotation=90, color="red", ha="center", va="bottom", fontsize=7)
        ax.set_xticks(range(len(cols)))
        ax.set_xticklabels(cols, rotation=30 if max(len(c) for c in cols) > 6 else 0, ha="right", fontsize=7)
        ax.set_title(metric, fontsize=9)
        ax.axhline(0, color="k", lw=0.5)
    for ax in list(axes.flat)[len(metrics):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=6)
    fig.suptitle(table.title, fontsize=9)
    fig.tight_layout()
    _save_fig(fig, path)
    plt.close(fig)


def learning_curves(jobs: list[Job], selector: dict, key: str = "train/reward") -> tuple[list, list, list, int]:
    """(frames, mean, std, seeds) of ``key`` in metrics.csv over the ok jobs matching ``selector``;
    runs with ground pre-training are offset by its frames (thesis Figure 3.3)."""
    curves = []
    for j in jobs:
        if not (j.ok and matches(j, selector) and (j.path / "metrics.csv").exists()):
            continue
        offset = (j.summary.get("pretrain") or {}).get("frames", 0)
        with open(j.path / "metrics.csv", newline="") as f:
            rows = [r for r in csv.DictReader(f) if r.get(key) not in (None, "")]
        curves.append([(float(r["frames"]) + offset, float(r[key])) for r in rows])
    if not curves:
        return [], [], [], 0
    n = min(len(c) for c in curves)
    frames = [curves[0][i][0] for i in range(n)]
    mean = [sum(c[i][1] for c in curves) / len(curves) for i in range(n)]
    std = [math.sqrt(sum((c[i][1] - mean[i]) ** 2 for c in curves) / len(curves)) for i in range(n)]
    return frames, mean, std, len(curves)


def plot_curves(table: Table, results: list[CellResult], jobs: list[Job], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    seen = _ordered((r.entry.column, tuple(sorted(r.entry.cells["x"].items()))) for r in results)
    carried = {r.entry.column: r.carried_from for r in results if r.carried_from}
    for label, sel in seen:
        for ax, key in zip(axes, ("train/reward", "train/success_rate")):
            x, m, s, k = learning_curves(jobs, dict(sel), key)
            if not x:
                why = f"carried over {MARK}: final values only, its runs are not in this sweep" \
                    if label in carried else "no finished run"
                ax.plot([], [], label=f"{label} ({why})")
                continue
            ax.plot(x, m, marker="o", ms=2.5, label=f"{label} ({k} seeds)")
            ax.fill_between(x, [a - b for a, b in zip(m, s)], [a + b for a, b in zip(m, s)], alpha=0.2)
    for ax, key in zip(axes, ("episode reward (team, training)", "success rate (training)")):
        ax.set_xlabel("environment steps (transfer: offset by ground pre-training)")
        ax.set_ylabel(key)
        ax.legend(fontsize=7)
    fig.suptitle(table.title, fontsize=9)
    fig.tight_layout()
    _save_fig(fig, path)
    plt.close(fig)
