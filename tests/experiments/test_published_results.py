"""The published results (docs/results/<table>/): every committed report parses, was produced by a table
and a config that still exist, names the thesis's value for each cell where the thesis prints one, and
says how it was produced (command, commit, machine, wall time). A renamed table, row, column or metric
fails here, not silently on the results page."""
import csv
import functools
import json
import re
from pathlib import Path

import pytest

from spacemarl.report import REPORT_FILES, TABLES, thesis_values
from spacemarl.report.run_report import RUN_REPORTS

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results"
EXPERIMENTS = ROOT / "spacemarl" / "conf" / "experiment"
FOLDERS = sorted(p.parent for p in RESULTS.glob("*/report.csv"))
PUBLISHED = [p for p in FOLDERS if p.name not in RUN_REPORTS]  # the training tables (spacemarl.report)
SINGLE = [p for p in FOLDERS if p.name in RUN_REPORTS]  # chapter 5, figure 4.2 (spacemarl.report.run_report)
GAME_THESIS = ROOT / "spacemarl" / "game" / "thesis_values.json"


def test_results_are_published():
    assert PUBLISHED, f"no report under {RESULTS}"
    assert (RESULTS / "README.md").exists(), "docs/results/README.md (the results page) is missing"


@pytest.mark.parametrize("folder", PUBLISHED, ids=[p.name for p in PUBLISHED])
def test_a_published_report_matches_its_table_and_the_thesis(folder):
    table = folder.name
    assert table in TABLES, f"{folder}: no table {table!r}; tables: {', '.join(sorted(TABLES))}"
    assert (EXPERIMENTS / f"{table}.yaml").exists(), f"{folder}: conf/experiment/{table}.yaml is gone"
    for name in REPORT_FILES:
        assert (folder / name).exists(), f"{folder / name} is missing"
    with open(folder / "report.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows, f"{folder}/report.csv has no cells"
    entries = {(e.row, e.column) for e in TABLES[table].entries}
    printed = thesis_values().get(table, {})
    for r in rows:
        assert r["table"] == table, r
        assert (r["row"], r["column"]) in entries, f"{folder}: cell {r['row']!r} / {r['column']!r} is no longer a cell"
        thesis = printed.get(r["row"], {}).get(r["column"])
        assert r["thesis"] == ("" if thesis is None else thesis), f"{folder}: {r['row']} / {r['column']}"
        assert r["status"] in ("ok", "partial", "failed", "incomplete", "not run", "undefined"), r
        if r["status"] in ("ok", "partial"):
            assert float(r["ours_mean"]) == float(r["ours_mean"]), r  # a number, not nan
    check_provenance(folder)


def check_provenance(folder: Path) -> None:
    md = (folder / "report.md").read_text()
    assert "Sitting" in md and "commit `" in md and "cores" in md and "Wall time:" in md, \
        f"{folder}/report.md does not say how it was produced"


def _game_thesis_columns(table: str) -> dict[str, list[str]]:
    """The thesis's values a game table's CSV must print, by CSV column, in row order."""
    t = json.loads(GAME_THESIS.read_text())
    if table == "table5_3":
        return {"F/G": [f"{r[0]:g}" for r in t[table]["rows"]], "thesis %": [str(r[1]) for r in t[table]["rows"]]}
    if table == "table5_8":
        return {"n": [str(r[0]) for r in t[table]["rows"]], "thesis": [r[2] for r in t[table]["rows"]]}
    if table == "table5_6":
        rows = t[table]["rows"]
        return {"thesis time": [r[0] for r in rows], "thesis dT": [r[1] for r in rows],
                "thesis true (km)": [str(r[2]) for r in rows], "thesis EKF (km)": [str(r[3]) for r in rows],
                "thesis error %": [str(r[1]) for r in t["table5_7"]["rows"]]}
    return {}  # fig5_1, fig4_2: the thesis prints a figure, no values


@pytest.mark.parametrize("folder", SINGLE, ids=[p.name for p in SINGLE])
def test_a_published_single_run_report_prints_the_thesis_values(folder):
    table = folder.name
    assert (EXPERIMENTS / f"{table}.yaml").exists(), f"{folder}: conf/experiment/{table}.yaml is gone"
    assert (folder / "report.md").exists()
    if table in ("fig5_1", "fig4_2"):
        assert (folder / "report.png").read_bytes()[:4] == b"\x89PNG"
    with open(folder / "report.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows, f"{folder}/report.csv has no rows"
    for column, want in _game_thesis_columns(table).items():
        assert column in rows[0], f"{folder}: no column {column!r}; columns: {list(rows[0])}"
        assert [r[column] for r in rows[:len(want)]] == want, f"{folder}: {column}"
    check_provenance(folder)


# ---------------------------------------------------------------- the pages quote the reports
NUMBER = r"[+-]?\d+(?:\.\d+)?"
MEAN_SD = re.compile(rf"({NUMBER})\s*%?\s*±\s*({NUMBER})")
ONE = re.compile(rf"\s*({NUMBER})\s*%?\s*$")  # a cell's own number, before its "(thesis)"
THESIS = re.compile(rf"\s*({NUMBER})\s*%?\s*\)")
TABLE_BLOCK = re.compile(r"((?:^\|.*\n)+)", re.M)


def agrees(printed: str, value: float | None) -> bool:
    """``printed`` is ``value`` rounded to the digits it shows."""
    if value is None:
        return False
    digits = len(printed.split(".")[1]) if "." in printed else 0
    return abs(float(printed) - value) <= 0.5 * 10 ** -digits + 1e-9 * max(1.0, abs(value))


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def quoted_values(page: Path) -> list[tuple[str, str, list[str], str]]:
    """(kind, printed, report folders, where) for every number a markdown table of ``page`` quotes from a
    report: each ``mean ± sd``, in a column headed "... (thesis)" each cell's own number ("mean")
    and its parenthesised thesis value ("thesis"), and in any other column whose header says "thesis"
    every number of a cell of numbers only ("thesis"). A table's reports are the ``docs/results/<table>/``
    folders its section (the text since the last heading) names before it."""
    text = page.read_text()
    found = []
    parts = TABLE_BLOCK.split(text)
    for i in range(1, len(parts), 2):
        section = "".join(parts[:i]).split("\n#")[-1]
        folders = sorted(set(re.findall(r"docs/results/(\w+)/", section)))
        if not folders:
            continue
        header = None
        first = "".join(parts[:i]).count("\n") + 1
        for number, line in enumerate(parts[i].splitlines(), first):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if set("".join(cells)) <= set("-: "):
                continue
            if header is None or len(cells) != len(header):
                header = cells
                continue
            for head, cell in zip(header, cells):
                where = f"{page.name}:{number}: {line.strip()[:80]!r}, column {head!r}"
                ours, _, thesis = re.sub(r"[*`†]", "", cell).partition("(")
                pair = MEAN_SD.search(ours)
                if pair:
                    found.append(("mean ± sd", f"{pair[1]} ± {pair[2]}", folders, where))
                elif "(thesis)" in head and (own := ONE.match(ours)):
                    found.append(("mean", own[1], folders, where))
                if "(thesis)" in head and (quoted := THESIS.match(thesis)):
                    found.append(("thesis", quoted[1], folders, where))
                elif "thesis" in head and "(thesis)" not in head and re.fullmatch(r"[\d.+\-%/ ]+", cell):
                    found += [("thesis", x, folders, where) for x in re.findall(NUMBER, cell)]  # "0.21 / 0.84 / 56"
    return found


@functools.cache
def _report_cells(folder: str) -> tuple[tuple[str, str, float | None, float | None, float | None], ...]:
    """(row, column, mean, sd, thesis value) of every cell of a published report (read once per folder)."""
    with open(RESULTS / folder / "report.csv", newline="") as f:
        return tuple((r["row"], r["column"], _number(r["ours_mean"]), _number(r["ours_std"]),
                      _number(r["thesis_value"])) for r in csv.DictReader(f))


def _matches(kind: str, printed: str, mean: float | None, sd: float | None, thesis: float | None) -> bool:
    if kind == "mean ± sd":
        m, s = printed.split(" ± ")
        return agrees(m, mean) and agrees(s, sd)
    return agrees(printed, mean if kind == "mean" else thesis)


@functools.cache
def _report_groups(folder: str) -> tuple[tuple, ...]:
    """The cells of each row and of each column of a published report."""
    groups: dict[tuple[int, str], list] = {}
    for cell in _report_cells(folder):
        for axis in (0, 1):
            groups.setdefault((axis, cell[axis]), []).append(cell)
    return tuple(tuple(g) for g in groups.values())


def mismatches(page: Path) -> list[str]:
    """Every number ``quoted_values`` finds that no cell of the section's reports rounds to, and every
    table line whose numbers, each found somewhere, come from no single report row (nor, for a table
    laid out with metrics as rows, from no single report column)."""
    lines: dict[str, list[tuple[str, str, list[str], str]]] = {}
    for quoted in quoted_values(page):
        lines.setdefault(quoted[3].rsplit(", column ", 1)[0], []).append(quoted)
    bad = []
    for line, quoted in lines.items():
        folders = quoted[0][2]
        cells = [c for folder in folders for c in _report_cells(folder)]
        missing = [f"{where}: {kind} {printed} is in no cell of {', '.join(folders)}"
                   for kind, printed, _, where in quoted if not any(_matches(kind, printed, *c[2:]) for c in cells)]
        groups = [g for folder in folders for g in _report_groups(folder)]
        if missing:
            bad += missing
        elif not any(all(any(_matches(k, p, *c[2:]) for c in g) for k, p, *_ in quoted) for g in groups):
            bad.append(f"{line}: its numbers {[p for _, p, *_ in quoted]} are in no single row or column "
                       f"of {', '.join(folders)}")
    return bad


@pytest.mark.parametrize("page", [RESULTS / "README.md", ROOT / "README.md"], ids=["results page", "README"])
def test_the_pages_quote_the_published_reports(page):
    """A number the results page or the README prints in a table of a published report's section is
    that report's (to the digits printed), and a table line's numbers are one report row's (or, where a
    table lists metrics as rows, one report column's): a rerun or a typo cannot leave a stale number behind,
    nor a number copied from the neighbouring row."""
    quoted = quoted_values(page)
    assert len(quoted) > 100, f"{page}: only {len(quoted)} quoted numbers found; has the page's format changed?"
    bad = mismatches(page)
    assert not bad, "\n".join(bad)


def test_a_number_a_page_quotes_wrong_is_found(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("### Table 3.2 (`docs/results/table3_2/`)\n\n| n | S % (thesis) |\n|---|---|\n"
                    "| 3 | 100 ± 0 (98) |\n| 5 | 100 ± 1 (98) |\n| 5 | 99 (98) |\n| 5 | 100 (97.5) |\n")
    assert [k for k, *_ in quoted_values(page)] == ["mean ± sd", "thesis", "mean ± sd", "thesis", "mean",
                                                    "thesis", "mean", "thesis"]
    bad = mismatches(page)
    assert len(bad) == 3 and "100 ± 1" in bad[0] and "mean 99" in bad[1] and "thesis 97.5" in bad[2], bad
    page.write_text("### Table 3.2 (`docs/results/table3_2/`)\n\n| | ours | thesis S % / T |\n|---|---|---|\n"
                    "| n = 3 | 100 ± 0 | 98 / 0.44 |\n| n = 5 | 100 ± 0 | 98 / 0.45 |\n| | | no numbers for 3.3 |\n")
    assert [p for k, p, *_ in quoted_values(page) if k == "thesis"] == ["98", "0.44", "98", "0.45"]
    assert [b.split(": ")[-1] for b in mismatches(page)] == ["thesis 0.45 is in no cell of table3_2"]
    # each number is in some cell, but not in one row: CACOM's #col at N = 10 (0.23) misprinted as
    # DGN's at N = 5 (0.24)
    page.write_text("### Table 4.2 (`docs/results/table4_2/`)\n\n| N | method | S % (thesis) | T (thesis) | "
                    "#col (thesis) |\n|---|---|---|---|---|\n| 10 | CACOM | 0 (0) | 0.99 (0.98) | 0.23 (1.46) |\n"
                    "| 10 | CACOM | 0 (0) | 0.99 (0.98) | 0.24 (1.46) |\n")
    bad = mismatches(page)
    assert len(bad) == 1 and "0.24 (1.46)" in bad[0] and "no single row or column" in bad[0], bad
