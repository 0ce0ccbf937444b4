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
import math
import shlex
from pathlib import Path

from spacemarl.report.carry import (CARRIED_COLUMN, INCOMPLETE_COLUMN, SEED_IDS_COLUMN, UNDEFINED_COLUMN, UNKNOWN_SEED, Carried, carry_into,
                                   merge_seeds, provenance_lines, read_carried)
from spacemarl.report.cells import (CellResult, _ordered, _split_row, evaluate_entry, matches, parse_printed,
                                    thesis_values)
from spacemarl.report.collect import NON_CELL_KEYS, Job, cell_key, collect_jobs, override_map, read_manifest
from spacemarl.report.plots import learning_curves, plot_bars, plot_curves
from spacemarl.report.provenance import SITTINGS, hard_breaks, header_lines
from spacemarl.report.tables import TABLES, Table
from spacemarl.utils.io import atomic_write, atomic_write_text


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
    bad = [j for j in jobs if not j.ok and not j.running]
    if bad:
        lines += ["", "## Rerun the cells that did not finish", "",
                  "Each command reruns one cell into this sweep directory (add `resume=true` to continue from its "
                  "last checkpoint); the report is then regenerated.", "", "```bash"]
        for j in bad:
            lines.append(rerun_command(j, sweep_dir))
        lines.append("```")
    running = sum(j.running for j in jobs)
    if running:
        lines += ["", f"{running} cell{'s are' if running > 1 else ' is'} still running (marked above); regenerate "
                  "this report when they end."]
    return "\n".join(lines) + "\n"


def _carried_header(results: list[CellResult], carried: Carried | None) -> list[str]:
    sources = _ordered(r.carried_from for r in results if r.carried_from)
    partly = any(r.carried_seeds for r in results)
    return hard_breaks(provenance_lines(carried, sources, partly)) + [""] if sources else []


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
                "seed_values", "thesis", "thesis_value", "problems", CARRIED_COLUMN, SEED_IDS_COLUMN,
                UNDEFINED_COLUMN, INCOMPLETE_COLUMN])
    for r in results:
        w.writerow([table.name, r.entry.row, r.entry.column, r.state,
                    "" if not r.values else repr(r.mean), "" if math.isnan(r.std) else repr(r.std),
                    len(r.values), r.expected, ";".join(repr(v) for v in r.values),
                    "" if r.thesis is None else r.thesis, "" if r.thesis is None else repr(parse_printed(r.thesis)),
                    " / ".join(r.problems), r.carried_from,
                    "" if UNKNOWN_SEED in r.seeds_ok else ";".join(r.seeds_ok), len(r.undefined), len(r.incomplete)])
    return buf.getvalue()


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
        row = None if carried is None else carried.cells.get((r.entry.row, r.entry.column))
        if row is not None and r.state == "not run":
            carry_into(r, row)
        elif row is not None:  # this sweep ran the cell: it may still lack seeds the published one has
            merge_seeds(r, row)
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
            "failed_job_keys": [cell_key(j.overrides) for j in failed],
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


__all__ = ["write_report", "publish", "thesis_values", "TABLES", "REPORT_FILES", "CellResult", "evaluate_entry",
           "matches", "parse_printed", "learning_curves"]
