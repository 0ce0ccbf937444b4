"""Cells carried over from a report published earlier: ``python -m spacemarl.report <sweep> --carry-over
docs/results``.

A long table is run in sittings, and a sitting's run directories can be lost (another machine, a
cleaned scratch disk) while its published report survives. With ``--carry-over`` the new sweep's report
takes every cell the new sweep did not run from the published ``report.csv`` (its per-seed values, its
seed count, its problems), marks each such cell with ``†`` and quotes the published report's provenance
block (sweep, sittings, wall time) under its own. A cell the new sweep ran always wins.

Carrying over from the report this same sweep published before is allowed, so one command can be
rerun as cells finish: then only that report's own carried cells and carried provenance are taken
(the rest are this sweep's, read afresh). A carried cell that was ``incomplete`` is not carried: its
run is lost, and it reads ``not run`` until a sweep runs it.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

MARK = "†"
CARRIED_COLUMN = "carried_from"  # report.csv column: the published folder a carried cell came from, else ""
CARRIED_STATES = ("ok", "partial", "undefined", "failed")


@dataclass
class Carried:
    """What a new report takes from a published one."""
    cells: dict[tuple[str, str], dict]  # (row, column) -> the published report.csv row, with CARRIED_COLUMN set
    provenance: list[str]  # markdown lines, each quoted with '> '


def _folder(path: Path, table: str) -> Path:
    for folder in (path, path / table):
        if (folder / "report.csv").exists() and (folder / "report.md").exists():
            return folder
    raise FileNotFoundError(f"--carry-over {path}: neither {path} nor {path / table} holds a published "
                            f"report (report.csv and report.md)")


def _header(md: str) -> list[str]:
    """The provenance lines of a report.md: between its title and the 'Each cell:' line."""
    lines = md.splitlines()
    try:
        end = next(i for i, ln in enumerate(lines) if ln.startswith("Each cell:"))
    except StopIteration:
        raise ValueError("the published report.md has no 'Each cell:' line after its provenance") from None
    return [ln.rstrip() for ln in lines[1:end] if ln.strip()]


def _sweep_of(header: list[str]) -> str | None:
    for ln in header:
        if ln.startswith("Sweep: `"):
            return ln[len("Sweep: `"):].split("`", 1)[0]
    return None


def read_carried(path: str | Path, table: str, sweep_dir: Path) -> Carried:
    """The cells and provenance that the report of ``table`` in ``sweep_dir`` takes from the report
    published at ``path`` (a table's folder, or the folder holding ``<table>/``)."""
    folder = _folder(Path(path), table)
    with open(folder / "report.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    tables = {r["table"] for r in rows}
    if tables != {table}:
        raise ValueError(f"--carry-over {folder}: its report is of {', '.join(sorted(tables)) or 'no table'}, "
                         f"not of {table}")
    header = _header((folder / "report.md").read_text())
    same_sweep = _sweep_of(header) == str(sweep_dir)
    if same_sweep:  # this sweep's own earlier report: only what it had carried itself
        cells = {(r["row"], r["column"]): r for r in rows if r.get(CARRIED_COLUMN)}
        provenance = [ln for ln in header if ln.startswith(">")]
    else:
        cells = {(r["row"], r["column"]): {**r, CARRIED_COLUMN: r.get(CARRIED_COLUMN) or str(folder)}
                 for r in rows}
        provenance = ["> " + ln for ln in header]
    cells = {k: r for k, r in cells.items() if r["status"] in CARRIED_STATES}
    return Carried(cells=cells, provenance=provenance)


def carry_into(result, row: dict) -> None:
    """Fill a CellResult that the new sweep did not run from a published report.csv row."""
    values = [float(v) for v in row["seed_values"].split(";") if v]
    problems = [p for p in row["problems"].split(" / ") if p]
    expected = int(row["seeds_expected"])
    result.values, result.seeds_ok, result.problems = values, [f"carried {i}" for i in range(len(values))], problems
    missing = [f"carried {i}" for i in range(max(0, expected - len(values) - len(problems)))]
    if row["status"] == "partial" and not problems:  # seeds without a value, no failure: they were incomplete
        result.incomplete = missing
    else:  # ok, or failed / partial beside failures: the seeds without a value were undefined
        result.undefined = missing
    result.expected = expected
    result.carried_from = row[CARRIED_COLUMN]


def provenance_lines(carried: Carried, sources: list[str]) -> list[str]:
    """The report's paragraph on its carried cells: where they came from, then that report's provenance."""
    where = ", ".join(f"`{s}`" for s in sources)
    return [f"Cells marked {MARK} are carried over from the report published in {where}: their run directories "
            f"are not in this sweep. That report's provenance:", *carried.provenance]
