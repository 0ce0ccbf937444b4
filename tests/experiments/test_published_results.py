"""The published results (docs/results/<table>/): every committed report parses, was produced by a table
and a config that still exist, names the thesis's value for each cell where the thesis prints one, and
says how it was produced (command, commit, machine, wall time). A renamed table, row, column or metric
fails here, not silently on the results page."""
import csv
import json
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
