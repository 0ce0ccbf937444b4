"""The published results (docs/results/<table>/): every committed report parses, was produced by a table
and a config that still exist, names the thesis's value for each cell where the thesis prints one, and
says how it was produced (command, commit, machine, wall time). A renamed table, row, column or metric
fails here, not silently on the results page."""
import csv
from pathlib import Path

import pytest

from spacemarl.report import REPORT_FILES, TABLES, thesis_values

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results"
EXPERIMENTS = ROOT / "spacemarl" / "conf" / "experiment"
PUBLISHED = sorted(p.parent for p in RESULTS.glob("*/report.csv"))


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
        assert r["status"] in ("ok", "partial", "failed", "not run"), r
        if r["status"] in ("ok", "partial"):
            assert float(r["ours_mean"]) == float(r["ours_mean"]), r  # a number, not nan
    md = (folder / "report.md").read_text()
    assert "Sitting" in md and "commit `" in md and "cores" in md and "Wall time:" in md, \
        f"{folder}/report.md does not say how it was produced"
