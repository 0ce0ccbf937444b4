"""Reports of the chapter 3 table multiruns: ``python -m spacemarl.report <sweep dir>``.

:func:`write_report` reads whatever cells exist in a sweep directory and writes ``report.md``,
``report.csv`` and ``report.png`` there: the table in the thesis's layout, our mean ± std over
seeds beside the thesis's value for every cell, failed / interrupted / missing cells marked as
such, and a figure. It is regenerable at any time (after rerunning one cell, say); it is also run
by :class:`spacemarl.report.callback.ReportCallback` when a multirun ends.
"""
from __future__ import annotations

import csv
import io
import json
import math
import shlex
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from spacemarl.report.carry import CARRIED_COLUMN, MARK, Carried, carry_into, provenance_lines, read_carried
from spacemarl.report.collect import NON_CELL_KEYS, Job, collect_jobs, override_map, read_manifest
from spacemarl.report.provenance import SITTINGS, hard_breaks, header_lines
from spacemarl.report.tables import TABLES, Entry, Table
from spacemarl.utils.io import atomic_write, atomic_write_text



THESIS_VALUE_FILES = tuple(Path(__file__).resolve().parent.parent / "data" / f"thesis_values_ch{c}.json"
                           for c in (3, 4))


def thesis_values() -> dict:
    """The thesis's printed values, {table: {row: {column: text}}} (chapters 3 and 4)."""
    out: dict = {}
    for path in THESIS_VALUE_FILES:
        with open(path) as f:
            out.update({k: v for k, v in json.load(f).items() if k != "_source"})
    return out


def parse_printed(text: str | None) -> float:
    """'± 6.32' -> 6.32, '13.0%' -> 13.0, '98' -> 98.0; nan when absent."""
    if text is None:
        return math.nan
    try:
        return float(str(text).replace("±", "").replace("%", "").strip())
    except ValueError:
        return math.nan


def _norm(v):
    if isinstance(v, str):
        try:
            v = yaml.safe_load(v)
        except yaml.YAMLError:
            return v.strip().lower()
    if isinstance(v, bool):
        return v
    if isinstance(v, (int, float)):
        return float(v)
    if isinstance(v, (list, tuple)):
        return tuple(_norm(x) for x in v)
    return str(v).strip().lower()


def _job_value(job: Job, key: str):
    ov = job.values
    if key in ov:
        return ov[key]
    node = job.config
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def matches(job: Job, selector: dict) -> bool:
    return all(_norm(_job_value(job, k)) == _norm(v) for k, v in selector.items())


@dataclass
class CellResult:
    entry: Entry
    values: list[float] = field(default_factory=list)
    seeds_ok: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)  # "seed 1: failed (...)"
    undefined: list[str] = field(default_factory=list)  # seeds whose value is undefined (nan: e.g. 0 / 0)
    incomplete: list[str] = field(default_factory=list)  # seeds whose jobs are still running or were interrupted
    expected: int = 0
    thesis: str | None = None
    carried_from: str = ""  # the published report this cell was carried over from (spacemarl.report.carry)

    @property
    def state(self) -> str:
        if self.expected == 0:
            return "not run"
        if not self.values:
            if self.problems:
                return "failed"
            return "incomplete" if self.incomplete else "undefined"
        return "partial" if self.problems or self.incomplete else "ok"

    @property
    def mean(self) -> float:
        return sum(self.values) / len(self.values) if self.values else math.nan

    @property
    def std(self) -> float:
        v = self.values
        if len(v) < 2:
            return math.nan
        m = self.mean
        return math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1))

    def text(self) -> str:
        return self._text() + (f" {MARK}" if self.carried_from else "")

    def _text(self) -> str:
        fmt = self.entry.fmt
        if self.state == "not run":
            return "not run"
        if self.state == "failed":
            return "**FAILED**"
        if self.state == "undefined":
            return "undefined"
        if self.state == "incomplete":
            return "incomplete"
        s = fmt.format(self.mean)
        if len(self.values) > 1:
            s += " ± " + fmt.format(self.std).rstrip("%")
        if self.undefined:
            s += f" ({len(self.values)} of {len(self.values) + len(self.undefined)} seeds defined)"
        if self.problems:
            s += f" ({len(self.values)}/{self.expected} seeds, **{len(self.problems)} FAILED**)"
        if self.incomplete:
            s += f" ({len(self.values)}/{self.expected} seeds, {len(self.incomplete)} incomplete)"
        return s


def evaluate_entry(entry: Entry, jobs: list[Job]) -> CellResult:
    res = CellResult(entry)
    chosen = {name: [j for j in jobs if matches(j, sel)] for name, sel in entry.cells.items()}
    seeds = sorted({j.seed for js in chosen.values() for j in js}, key=lambda s: (len(s), s))
    res.expected = len(seeds)
    for seed in seeds:
        per = {name: [j for j in js if j.seed == seed] for name, js in chosen.items()}
        not_ok = {name: js[-1].status if js else "missing" for name, js in per.items() if not js or not js[-1].ok}
        if not_ok:
            if set(not_ok.values()) == {"incomplete"}:  # no summary, no error yet: running or interrupted
                res.incomplete.append(seed)
            else:
                res.problems.append(f"seed {seed}: " + ", ".join(f"{n}: {st}" for n, st in not_ok.items()))
            continue
        try:
            value = float(entry.value({name: js[-1] for name, js in per.items()}))
        except Exception as e:  # noqa: BLE001 - a cell whose outputs lack a field is a failed cell, shown
            res.problems.append(f"seed {seed}: could not compute ({type(e).__name__}: {e})")
            continue
        if math.isnan(value):  # the table's own definition gives no value here (e.g. a ratio over 0)
            res.undefined.append(seed)
            continue
        res.values.append(value)
        res.seeds_ok.append(seed)
    return res


def _split_row(row: str) -> tuple[str, str]:
    return tuple(row.split(" | ", 1)) if " | " in row else ("", row)  # type: ignore[return-value]


def _ordered(items):
    return list(dict.fromkeys(items))


def render_markdown(table: Table, results: list[CellResult], jobs: list[Job], sweep_dir: Path,
                    carried: Carried | None = None) -> str:
    cols = _ordered(r.entry.column for r in results)
    rows = _ordered(r.entry.row for r in results)
    by = {(r.entry.row, r.entry.column): r for r in results}
    walls = [float(j.summary["wall_time_s"]) for j in jobs if j.ok and j.summary and "wall_time_s" in j.summary]
    lines = [f"# {table.title}", "", f"Sweep: `{sweep_dir}`  ",
             *header_lines(read_manifest(sweep_dir).get(SITTINGS, []), walls), "",
             *_carried_header(results, carried),
             "Each cell: ours, mean ± std over seeds (sample std; none with one seed), then *the thesis's value*.",
             ""]
    lines.append("| " + " | ".join(["", ""] + cols) + " |")
    lines.append("|" + "---|" * (len(cols) + 2))
    last_group = None
    for row in rows:
        group, metric = _split_row(row)
        cells = []
        for c in cols:
            r = by.get((row, c))
            if r is None:
                cells.append("")
                continue
            th = f" · *{r.thesis}*" if r.thesis is not None else ""
            cells.append(r.text() + th)
        lines.append("| " + " | ".join([group if group != last_group else "", metric] + cells) + " |")
        last_group = group
    lines.append("")
    for n in table.notes:
        lines.append(f"Note: {n}")
        lines.append("")
    n_ok = sum(j.ok for j in jobs)
    lines += [f"## Cells ({n_ok} of {len(jobs)} jobs ok)", "", "| job | seed | status | detail |", "|---|---|---|---|"]
    for j in sorted(jobs, key=lambda j: (j.status == "ok", str(j.path or ""))):
        name = j.path.name if j.path is not None else ",".join(o for o in j.overrides if "experiment" not in o)
        detail = ""
        if not j.ok:
            first = (j.error.strip().splitlines() or [""])[-1][:200]
            detail = first.replace("|", "/")
        elif j.summary:
            detail = f"{j.summary.get('frames', '?')} frames, {j.summary.get('wall_time_s', 0):.0f} s"
        lines.append(f"| `{name}` | {j.seed} | {'**' + j.status.upper() + '**' if not j.ok else 'ok'} | {detail} |")
    bad = [j for j in jobs if not j.ok]
    if bad:
        lines += ["", "## Rerun the cells that did not finish", "",
                  "Each command reruns one cell into this sweep directory (add `resume=true` to continue from its "
                  "last checkpoint); the report is then regenerated.", "", "```bash"]
        for j in bad:
            lines.append(rerun_command(j, sweep_dir))
        lines.append("```")
    return "\n".join(lines) + "\n"


def _carried_header(results: list[CellResult], carried: Carried | None) -> list[str]:
    sources = _ordered(r.carried_from for r in results if r.carried_from)
    return hard_breaks(provenance_lines(carried, sources)) + [""] if sources else []


def rerun_command(job: Job, sweep_dir: Path) -> str:
    """The command that reruns ``job`` alone into ``sweep_dir``, with the launcher it ran under."""
    ov = [o for o in job.overrides if not o.startswith("hydra.sweep.dir=")]
    ov += [o for o in job.hydra_overrides if not o.startswith("hydra.sweep.dir=")]
    return "python -m spacemarl.run " + " ".join(shlex.quote(o) for o in ov) + \
        f" hydra.sweep.dir={shlex.quote(str(sweep_dir))}"


def render_csv(table: Table, results: list[CellResult]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["table", "row", "column", "status", "ours_mean", "ours_std", "seeds_ok", "seeds_expected",
                "seed_values", "thesis", "thesis_value", "problems", CARRIED_COLUMN])
    for r in results:
        w.writerow([table.name, r.entry.row, r.entry.column, r.state,
                    "" if not r.values else repr(r.mean), "" if math.isnan(r.std) else repr(r.std),
                    len(r.values), r.expected, ";".join(repr(v) for v in r.values),
                    "" if r.thesis is None else r.thesis, "" if r.thesis is None else repr(parse_printed(r.thesis)),
                    " / ".join(r.problems), r.carried_from])
    return buf.getvalue()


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


def table_name(sweep_dir: Path, jobs: list[Job]) -> str:
    man = read_manifest(sweep_dir)
    if man.get("experiment") in TABLES:
        return man["experiment"]
    for j in jobs:
        name = j.config.get("experiment") or override_map(j.overrides).get("experiment")
        if name in TABLES:
            return name
    raise ValueError(f"cannot tell which table {sweep_dir} holds (no sweep_manifest.json and no job config naming "
                     f"one of {', '.join(TABLES)}); pass --table")


def write_report(sweep_dir: str | Path, table: str | None = None, carry_over: str | Path | None = None) -> dict:
    """Write report.md / report.csv / report.png into ``sweep_dir``; returns a short summary.

    ``carry_over``: a published report (``docs/results`` or ``docs/results/<table>``) whose cells fill
    those this sweep did not run (:mod:`spacemarl.report.carry`)."""
    sweep_dir = Path(sweep_dir).resolve()
    if not sweep_dir.is_dir():
        raise FileNotFoundError(f"sweep directory {sweep_dir} does not exist")
    jobs = collect_jobs(sweep_dir, NON_CELL_KEYS)
    name = table or table_name(sweep_dir, jobs)
    spec = TABLES[name]
    values = thesis_values().get(name, {})
    results = []
    for e in spec.entries:
        r = evaluate_entry(e, jobs)
        r.thesis = values.get(e.row, {}).get(e.column)
        results.append(r)
    carried = read_carried(carry_over, name, sweep_dir) if carry_over is not None else None
    for r in results:
        if carried is not None and r.state == "not run" and (r.entry.row, r.entry.column) in carried.cells:
            carry_into(r, carried.cells[(r.entry.row, r.entry.column)])
    if spec.figure == "curves":  # a curve whose method this sweep did not run (e.g. fig3_3 without methods=all)
        results = [r for r in results if r.state != "not run"]
    md = render_markdown(spec, results, jobs, sweep_dir, carried)
    atomic_write_text(sweep_dir / "report.md", md)
    atomic_write_text(sweep_dir / "report.csv", render_csv(spec, results))
    if spec.figure == "curves":
        plot_curves(spec, results, jobs, sweep_dir / "report.png")
    else:
        plot_bars(spec, results, sweep_dir / "report.png")
    failed = [j for j in jobs if not j.ok]
    return {"table": name, "report": str(sweep_dir / "report.md"), "jobs": len(jobs), "failed_jobs": len(failed),
            "failed_cells": sum(r.state in ("failed", "partial", "incomplete") for r in results),
            "carried_cells": sum(bool(r.carried_from) for r in results), "markdown": md}


REPORT_FILES = ("report.md", "report.csv", "report.png")


def publish(report: dict, dest_root: str | Path) -> Path:
    """Copy the report files of ``report`` (what :func:`write_report` returned; not the run directories)
    into ``dest_root/<table>/``, each file atomically; returns that folder (e.g. docs/results/table3_3)."""
    dest = Path(dest_root) / report["table"]
    for name in REPORT_FILES:
        src = Path(report["report"]).parent / name
        if src.exists():
            data = src.read_bytes()
            atomic_write(dest / name, lambda tmp, data=data: Path(tmp).write_bytes(data), suffix=src.suffix)
    return dest


__all__ = ["write_report", "publish", "thesis_values", "TABLES", "REPORT_FILES"]
