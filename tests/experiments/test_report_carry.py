"""Carrying cells over from a published report (spacemarl.report.carry): a cell the new sweep did not run
keeps its published per-seed values and is marked; a cell the new sweep ran wins; the published report's
provenance is quoted; republishing the same sweep is idempotent; a report of another table is refused."""
import csv
import json

import pytest

from spacemarl.report import write_report
from spacemarl.report.__main__ import main as report_main
from tests.experiments.test_report import fe, make_job, rows

BASE = ["+experiment=table3_3", "budget=smoke"]


def sweep_with(path, cells, command):
    """A table3_3 sweep with one sitting; cells: {(inclination, seed): reward or 'error'}."""
    for (inc, seed), reward in cells.items():
        ov = BASE + [f"env.inclination_deg={inc}", f"seed={seed}"]
        if reward == "error":
            make_job(path, ov, error="Traceback ...\nRuntimeError: boom")
        else:
            make_job(path, ov, fe(reward))
    sitting = {"command": command, "commit": "c0ffee", "machine": "2 cores, x86_64, Linux", "started": "then"}
    (path / "sweep_manifest.json").write_text(json.dumps({"experiment": "table3_3", "jobs": [],
                                                          "sittings": [sitting]}))
    return path


def test_cells_not_run_are_carried_over_marked_and_the_new_sweep_wins(tmp_path):
    docs = tmp_path / "docs"
    old = sweep_with(tmp_path / "old", {(0, 0): 10.0, (0, 1): 20.0, (28, 0): 7.0, (45, 0): "error", (45, 1): 3.0},
                     "python -m spacemarl.run old-sitting")
    assert report_main([str(old), "--quiet", "--publish", str(docs)]) == 1  # one job failed
    new = sweep_with(tmp_path / "new", {(28, 0): 99.0, (54, 0): 4.0}, "python -m spacemarl.run new-sitting")

    out = write_report(new, carry_over=docs)
    r = rows(new)
    reward = lambda inc: r[("Average reward", f"{inc}°")]  # noqa: E731
    assert reward(0)["status"] == "ok" and reward(0)["seed_values"] == "10.0;20.0"
    assert float(reward(0)["ours_mean"]) == 15.0 and reward(0)["carried_from"] == str(docs / "table3_3")
    assert reward(28)["seed_values"] == "99.0" and reward(28)["carried_from"] == ""  # the new sweep's own cell
    assert reward(54)["seed_values"] == "4.0" and reward(54)["carried_from"] == ""
    assert reward(45)["status"] == "partial" and "seed 0: " in reward(45)["problems"]  # its failure is carried too
    assert out["carried_cells"] == sum(1 for v in r.values() if v["carried_from"])
    md = out["markdown"]
    line = next(ln for ln in md.splitlines() if ln.startswith("| ") and "Average reward" in ln)
    assert "| 15.00 ± 7.07 † · *170.10* | 99.00 · *166.33* |" in line, line
    assert "Cells marked † are carried over" in md and "> Sitting: `python -m spacemarl.run old-sitting`" in md
    assert "Sitting: `python -m spacemarl.run new-sitting`" in md
    # republishing the new sweep, carrying over from what it published itself, changes nothing
    assert report_main([str(new), "--quiet", "--carry-over", str(docs), "--publish", str(docs)]) == 0
    first_csv, first_md = (new / "report.csv").read_text(), (new / "report.md").read_text()
    assert report_main([str(new), "--quiet", "--carry-over", str(docs), "--publish", str(docs)]) == 0
    assert (new / "report.csv").read_text() == first_csv and (new / "report.md").read_text() == first_md
    assert first_md.count("old-sitting") == 1 and first_md.count("new-sitting") == 1
    # a third sweep carrying over from the merged report nests both provenances
    third = sweep_with(tmp_path / "third", {(54, 1): 5.0}, "python -m spacemarl.run third-sitting")
    md3 = write_report(third, carry_over=docs / "table3_3")["markdown"]
    assert "> Sitting: `python -m spacemarl.run new-sitting`" in md3
    assert "> > Sitting: `python -m spacemarl.run old-sitting`" in md3
    with open(third / "report.csv", newline="") as f:
        carried = {row["carried_from"] for row in csv.DictReader(f) if row["carried_from"]}
    assert carried == {str(docs / "table3_3")}


def test_an_incomplete_published_cell_is_not_carried(tmp_path):
    docs = tmp_path / "docs"
    old = sweep_with(tmp_path / "old", {(0, 0): 1.0}, "python -m spacemarl.run old")
    make_job(old, BASE + ["env.inclination_deg=28", "seed=0"])  # killed: no summary, no error
    make_job(old, BASE + ["env.inclination_deg=45", "seed=0"], fe(2.0))
    make_job(old, BASE + ["env.inclination_deg=45", "seed=1"])  # one seed of two killed
    report_main([str(old), "--quiet", "--publish", str(docs)])
    assert rows(old)[("Average reward", "28°")]["status"] == "incomplete"
    assert rows(old)[("Average reward", "45°")]["status"] == "partial"
    new = sweep_with(tmp_path / "new", {(54, 0): 4.0}, "python -m spacemarl.run new")
    md = write_report(new, carry_over=docs)["markdown"]
    assert rows(new)[("Average reward", "28°")]["status"] == "not run"
    assert rows(new)[("Average reward", "0°")]["status"] == "ok"
    assert rows(new)[("Average reward", "45°")]["status"] == "partial"  # still one seed short, as published
    assert "2.00 (1/2 seeds, 1 incomplete) †" in md


def test_carry_over_errors_name_the_bad_value(tmp_path):
    new = sweep_with(tmp_path / "new", {(0, 0): 1.0}, "python -m spacemarl.run new")
    with pytest.raises(FileNotFoundError, match="nowhere"):
        write_report(new, carry_over=tmp_path / "nowhere")
    other = tmp_path / "docs" / "table3_3"
    other.mkdir(parents=True)
    (other / "report.md").write_text("# t\n\nSweep: `x`\n\nEach cell: ...\n")
    (other / "report.csv").write_text("table,row,column,status,ours_mean,ours_std,seeds_ok,seeds_expected,"
                                      "seed_values,thesis,thesis_value,problems\ntable3_4,a,b,ok,1,,1,1,1,,,\n")
    with pytest.raises(ValueError, match="table3_4, not of table3_3"):
        write_report(new, carry_over=tmp_path / "docs")


def test_a_curves_report_carries_final_values_and_says_where_the_curve_is(tmp_path):
    """fig3_3: a carried method keeps its final evaluation; the figure cannot redraw its curve (no metrics.csv
    here) and says it was carried (final values only) rather than 'no finished run'."""
    def fig_sweep(path, method):
        for seed in (0, 1):
            d = make_job(path, ["+experiment=fig3_3", "budget=smoke", f"method={method}", f"seed={seed}"],
                         {"final_eval": {"reward": 1.0 + seed, "success_rate": 0.5, "episode_fraction": 0.4,
                                         "collisions_per_agent": 0.1}, "frames": 10, "wall_time_s": 1.0},
                         experiment="fig3_3")
            (d / "metrics.csv").write_text("frames,train/reward,train/success_rate\n5,0.5,0.1\n10,1.0,0.2\n")
        (path / "sweep_manifest.json").write_text(json.dumps({"experiment": "fig3_3", "jobs": []}))
        return path
    docs = tmp_path / "docs"
    report_main([str(fig_sweep(tmp_path / "old", "dgn")), "--quiet", "--publish", str(docs)])
    new = fig_sweep(tmp_path / "new", "vdn")
    out = write_report(new, carry_over=docs)
    r = rows(new)
    assert r[("Final reward", "DGN")]["seed_values"] == "1.0;2.0" and r[("Final reward", "DGN")]["carried_from"]
    assert r[("Final reward", "VDN")]["carried_from"] == "" and out["carried_cells"] == 4
    assert (new / "report.png").read_bytes()[:4] == b"\x89PNG"


def test_a_cell_run_for_some_seeds_takes_the_published_values_of_the_others(tmp_path):
    """Seed 0 ran in a sitting whose directory is lost; a new sweep runs seed 1. The cell is both: seed 0's
    published value (named, marked) beside seed 1's new one, in seed order; a published failure of a seed the
    new sweep did not run stays a failure; a seed both ran is the new sweep's; a row without seed ids (a
    report written before that column) is not merged; republishing is idempotent."""
    docs = tmp_path / "docs"
    old = sweep_with(tmp_path / "old", {(0, 0): 10.0, (28, 0): 7.0, (28, 1): "error", (45, 0): 2.0,
                                        (54, 0): 8.0}, "python -m spacemarl.run old")
    make_job(old, BASE + ["env.inclination_deg=0", "seed=1"])  # killed: incomplete
    report_main([str(old), "--quiet", "--publish", str(docs)])
    assert rows(old)[("Average reward", "0°")]["seed_ids"] == "0"
    published = docs / "table3_3" / "report.csv"
    with open(published, newline="") as f:  # 45°: as a report written before the seed_ids column
        table = list(csv.DictReader(f))
    for row in table:
        if row["column"] == "45°":
            row["seed_ids"] = ""
    with open(published, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)

    new = sweep_with(tmp_path / "new", {(0, 1): 30.0, (28, 2): 5.0, (45, 1): 4.0, (54, 0): 9.0},
                     "python -m spacemarl.run new")
    out = write_report(new, carry_over=docs)
    r = rows(new)
    zero, inc28, inc45, inc54 = (r[("Average reward", f"{i}°")] for i in (0, 28, 45, 54))
    assert (zero["status"], zero["seed_values"], zero["seed_ids"], zero["seeds_expected"]) == \
        ("ok", "10.0;30.0", "0;1", "2")
    assert zero["carried_from"] == str(docs / "table3_3")
    assert (inc28["status"], inc28["seed_values"], inc28["seed_ids"], inc28["seeds_expected"]) == \
        ("partial", "7.0;5.0", "0;2", "3")
    assert inc28["problems"].startswith("seed 1: ")
    assert (inc45["seed_values"], inc45["seed_ids"], inc45["carried_from"]) == ("4.0", "1", "")
    assert (inc54["seed_values"], inc54["seed_ids"], inc54["carried_from"]) == ("9.0", "0", "")
    md = out["markdown"]
    line = next(ln for ln in md.splitlines() if ln.startswith("| ") and "Average reward" in ln)
    assert "| 20.00 ± 14.14 (seed 0 †) · *170.10* |" in line, line
    assert "(seeds 0, 1 †)" in line and "| 4.00 · *" in line and "| 9.00 · *" in line, line
    assert "ran here for its other seeds" in md and "> Sitting: `python -m spacemarl.run old`" in md
    assert report_main([str(new), "--quiet", "--carry-over", str(docs), "--publish", str(docs)]) == 0  # its jobs are ok
    first_csv, first_md = (new / "report.csv").read_text(), (new / "report.md").read_text()
    assert report_main([str(new), "--quiet", "--carry-over", str(docs), "--publish", str(docs)]) == 0
    assert (new / "report.csv").read_text() == first_csv and (new / "report.md").read_text() == first_md


def test_seed_ids_that_do_not_match_the_values_are_an_error(tmp_path):
    docs = tmp_path / "docs"
    old = sweep_with(tmp_path / "old", {(0, 0): 10.0, (0, 1): 20.0}, "python -m spacemarl.run old")
    report_main([str(old), "--quiet", "--publish", str(docs)])
    published = docs / "table3_3" / "report.csv"
    text = published.read_text()
    assert ",0;1," in text  # the seed_ids of the cell's rows
    published.write_text(text.replace(",0;1,", ",0,"))
    new = sweep_with(tmp_path / "new", {(0, 2): 30.0}, "python -m spacemarl.run new")
    with pytest.raises(ValueError, match=r"1 seed_ids \('0'\) for 2 seed_values"):
        write_report(new, carry_over=docs)


def test_a_carried_cell_keeps_its_failed_and_incomplete_seeds_apart(tmp_path):
    """Seed 0 ok, seed 1 failed, seed 2 killed: carried into a sweep that does not run the cell, it still says one
    failed and one incomplete (an older report.csv without the count columns made the killed seed 'undefined')."""
    docs = tmp_path / "docs"
    old = sweep_with(tmp_path / "old", {(0, 0): 10.0, (0, 1): "error"}, "python -m spacemarl.run old")
    make_job(old, BASE + ["env.inclination_deg=0", "seed=2"])  # killed: incomplete
    report_main([str(old), "--quiet", "--publish", str(docs)])
    before = rows(old)[("Average reward", "0°")]
    assert (before["seeds_undefined"], before["seeds_incomplete"]) == ("0", "1")
    new = sweep_with(tmp_path / "new", {(28, 0): 5.0}, "python -m spacemarl.run new")
    write_report(new, carry_over=docs)
    after = rows(new)[("Average reward", "0°")]
    assert after["carried_from"] == str(docs / "table3_3")
    assert {k: after[k] for k in ("status", "seed_values", "seeds_expected", "seeds_undefined", "seeds_incomplete")} \
        == {k: before[k] for k in ("status", "seed_values", "seeds_expected", "seeds_undefined", "seeds_incomplete")}
    line = next(ln for ln in (new / "report.md").read_text().splitlines() if "| Average reward |" in ln)
    assert "10.00 (1/3 seeds, **1 FAILED**) (1/3 seeds, 1 incomplete) †" in line and "defined" not in line, line
