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

A cell the new sweep ran for some seeds only (seed 1, say, when seed 0 ran in a sitting whose directory
is lost) also takes the published values and failures of the seeds it did not run, and names them
(``0.25 ± 0.01 (seed 0 †)``). That needs the published row's ``seed_ids`` column (the seed of each value
in ``seed_values``); a row without it (reports written before that column) is carried whole or not at all.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

MARK = "†"
CARRIED_COLUMN = "carried_from"  # report.csv column: the published folder a carried cell came from, else ""
CARRIED_STATES = ("ok", "partial", "undefined", "failed")
SEED_IDS_COLUMN = "seed_ids"  # report.csv column: the seed of each value in seed_values, ';'-separated
UNDEFINED_COLUMN = "seeds_undefined"  # report.csv columns: how many seeds ran but give no value, and how many
INCOMPLETE_COLUMN = "seeds_incomplete"  # did not finish (reports written before these columns lack them)
UNKNOWN_SEED = "?"  # a carried value whose seed the published report did not record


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


def _values(row: dict) -> list[float]:
    return [float(v) for v in row["seed_values"].split(";") if v]


def _problems(row: dict) -> list[str]:
    return [p for p in row["problems"].split(" / ") if p]


def published_seed_ids(row: dict) -> list[str] | None:
    """The seed of each published value, or None where the row does not record them."""
    ids = [s for s in (row.get(SEED_IDS_COLUMN) or "").split(";") if s]
    values = _values(row)
    if not ids or UNKNOWN_SEED in ids:
        return None
    if len(ids) != len(values):
        raise ValueError(f"published report.csv row {row['row']!r} / {row['column']!r}: {len(ids)} seed_ids "
                         f"({row[SEED_IDS_COLUMN]!r}) for {len(values)} seed_values ({row['seed_values']!r})")
    return ids


def _problem_seed(problem: str) -> str | None:
    """'seed 1: failed (...)' -> '1'."""
    head = problem.split(":", 1)[0]
    return head[len("seed "):] if head.startswith("seed ") else None


def merge_seeds(result, row: dict) -> bool:
    """Add to a CellResult that the new sweep ran the published seeds it did not run (their values and
    failures); returns whether any was added. Nothing is added where the row records no seed ids. Seeds
    whose published value was undefined are not carried (``seed_ids`` names the seeds with a value only).
    """
    ids = published_seed_ids(row)
    if ids is None:
        return False
    ran = {*result.seeds_ok, *result.undefined, *result.incomplete,
           *(_problem_seed(p) for p in result.problems)}
    taken = [(s, v) for s, v in zip(ids, _values(row)) if s not in ran]
    failures = [p for p in _problems(row) if _problem_seed(p) not in ran and _problem_seed(p) is not None]
    if not taken and not failures:
        return False
    order = lambda s: (len(s), s)  # noqa: E731 - the order evaluate_entry gives seeds
    pairs = sorted([*zip(result.seeds_ok, result.values), *taken], key=lambda p: order(p[0]))
    result.seeds_ok, result.values = [s for s, _ in pairs], [v for _, v in pairs]
    result.problems = result.problems + failures
    result.expected += len(taken) + len(failures)
    result.carried_seeds = sorted([s for s, _ in taken] + [_problem_seed(p) for p in failures], key=order)
    result.carried_from = row[CARRIED_COLUMN]
    return True


def carry_into(result, row: dict) -> None:
    """Fill a CellResult that the new sweep did not run from a published report.csv row."""
    values, problems = _values(row), _problems(row)
    expected = int(row["seeds_expected"])
    ids = published_seed_ids(row) or [UNKNOWN_SEED] * len(values)
    result.values, result.seeds_ok, result.problems = values, ids, problems
    missing = [f"carried {i}" for i in range(max(0, expected - len(values) - len(problems)))]
    if row.get(UNDEFINED_COLUMN, "") != "" and row.get(INCOMPLETE_COLUMN, "") != "":
        n_undefined = int(row[UNDEFINED_COLUMN])
        result.undefined, result.incomplete = missing[:n_undefined], missing[n_undefined:]
    elif row["status"] == "partial" and not problems:  # an older report: seeds without a value and no failure
        result.incomplete = missing  # were incomplete;
    else:  # beside failures (or none missing), they are taken as undefined
        result.undefined = missing
    result.expected = expected
    result.carried_from = row[CARRIED_COLUMN]


def provenance_lines(carried: Carried, sources: list[str], partly: bool = False) -> list[str]:
    """The report's paragraph on its carried cells: where they came from, then that report's provenance."""
    where = ", ".join(f"`{s}`" for s in sources)
    seeds = (f" A cell that names seeds with {MARK} (`seed 0 {MARK}`) ran here for its other seeds and takes "
             f"the named ones from there." if partly else "")
    return [f"Cells marked {MARK} are carried over from the report published in {where}: their run directories "
            f"are not in this sweep.{seeds} That report's provenance:", *carried.provenance]
