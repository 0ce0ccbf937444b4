"""Report unit tests on hand-built sweep directories: failed and missing cells are shown as failed,
a cell still running (or interrupted) as incomplete, a rerun cell appears, thesis values cover every printed cell, eqs 3.11-3.12."""
import csv
import multiprocessing
import os
import json
import math
import time

import pytest
import yaml
from hydra.core.utils import JobReturn, JobStatus

from spacemarl.report import TABLES, parse_printed, thesis_values, write_report
from spacemarl.report.__main__ import main as report_main
from spacemarl.report.callback import MANIFEST_LOCK, add_to_manifest
from spacemarl.report.collect import read_manifest
from spacemarl.report.tables import improvement_per_scenario
from spacemarl.utils.io import file_lock, lock_holder

from tests.test_io import hold_in_child


def make_job(sweep, overrides, summary=None, error=None, experiment="table3_3"):
    name = ",".join(sorted(o for o in overrides if not o.startswith(("+experiment", "budget"))))
    d = sweep / name
    (d / ".hydra").mkdir(parents=True)
    (d / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(list(overrides)))
    (d / ".hydra" / "config.yaml").write_text(yaml.safe_dump({"experiment": experiment, "seed": 0}))
    if summary is not None:
        (d / "summary.json").write_text(json.dumps(summary))
    if error is not None:
        (d / "error.txt").write_text(error)
    return d


def fe(reward, success=0.5):
    return {"final_eval": {"reward": reward, "reward_std": 1.0, "success_rate": success,
                           "delta_v_per_agent_mps": 0.2, "burns_per_agent": 1.5, "episodes": 8}, "frames": 10,
            "wall_time_s": 1.0}


def rows(sweep):
    with open(sweep / "report.csv", newline="") as f:
        return {(r["row"], r["column"]): r for r in csv.DictReader(f)}


def test_failed_incomplete_missing_are_failed_and_a_rerun_appears(tmp_path):
    sweep = tmp_path / "sweep"
    base = ["+experiment=table3_3", "budget=smoke"]
    make_job(sweep, base + ["env.inclination_deg=0", "seed=0"], fe(10.0))
    make_job(sweep, base + ["env.inclination_deg=0", "seed=1"], fe(20.0))
    make_job(sweep, base + ["env.inclination_deg=28", "seed=0"], fe(5.0))
    make_job(sweep, base + ["env.inclination_deg=28", "seed=1"], error="Traceback ...\nRuntimeError: boom")
    crashed = make_job(sweep, base + ["env.inclination_deg=45", "seed=0"])  # no summary, no error: killed
    jobs = [base + [f"env.inclination_deg={i}", f"seed={s}"] for i in (0, 28, 45, 54) for s in (0, 1)]
    (sweep / "sweep_manifest.json").write_text(json.dumps({"experiment": "table3_3", "jobs": jobs}))

    out = write_report(sweep)
    assert out["table"] == "table3_3" and out["failed_jobs"] == 5  # 28/1 failed, 45/0 incomplete, 45/1 54/0 54/1 missing
    r = rows(sweep)
    ok = r[("Average reward", "0°")]
    assert ok["status"] == "ok" and float(ok["ours_mean"]) == 15.0
    assert math.isclose(float(ok["ours_std"]), math.sqrt(50.0)) and ok["thesis"] == "170.10"
    assert r[("Average reward", "28°")]["status"] == "partial"  # one seed ok, one failed
    assert "boom" not in r[("Average reward", "28°")]["problems"] and "failed" in r[("Average reward", "28°")]["problems"]
    assert r[("Average reward", "45°")]["status"] == "failed"  # incomplete + missing
    assert r[("Average reward", "54°")]["status"] == "failed"  # never started
    assert r[("Average reward", "63°")]["status"] == "not run"  # not part of this sweep
    md = (sweep / "report.md").read_text()
    assert "**FAILED**" in md and "RuntimeError: boom" in md and "INCOMPLETE" in md and "MISSING" in md
    assert "env.inclination_deg=45 seed=0" in md and f"hydra.sweep.dir={sweep.resolve()}" in md  # rerun command
    assert (sweep / "report.png").stat().st_size > 0

    # rerun the crashed cell alone: the report then includes it
    (crashed / "summary.json").write_text(json.dumps(fe(7.0)))
    write_report(sweep)
    r = rows(sweep)
    assert r[("Average reward", "45°")]["status"] == "partial"  # seed 0 now ok, seed 1 still missing
    assert float(r[("Average reward", "45°")]["ours_mean"]) == 7.0
    # rerun a failed cell: its error file is replaced by a summary
    fixed = sweep / "env.inclination_deg=28,seed=1"
    (fixed / "error.txt").unlink()
    (fixed / "summary.json").write_text(json.dumps(fe(9.0)))
    write_report(sweep)
    assert rows(sweep)[("Average reward", "28°")]["status"] == "ok"
    assert report_main([str(sweep), "--quiet"]) == 1  # still cells not ok: exit status 1


def test_cell_missing_a_field_is_failed_not_dropped(tmp_path):
    sweep = tmp_path / "s"
    make_job(sweep, ["env.n_agents=3", "seed=0"], fe(1.0), experiment="table3_2")  # no eval_n_agents in summary
    write_report(sweep)
    r = rows(sweep)
    assert r[("n=3 | T", "m=5")]["status"] == "failed" and "could not compute" in r[("n=3 | T", "m=5")]["problems"]
    assert r[("n=5 | T", "m=5")]["status"] == "not run"


def test_report_cli_errors(tmp_path, capsys):
    assert report_main([str(tmp_path / "nope")]) == 2
    (tmp_path / "empty").mkdir()
    assert report_main([str(tmp_path / "empty")]) == 2
    assert "pass --table" in capsys.readouterr().err


def test_thesis_values_cover_every_printed_cell():
    values = thesis_values()
    for name, table in TABLES.items():
        keys = {(e.row, e.column) for e in table.entries}
        printed = {(r, c) for r, cols in values.get(name, {}).items() for c in cols}
        ours_only = {k for k in keys if "(ours)" in k[0] or "(ours)" in k[1]}  # rows or columns of ours only
        if name == "fig3_3":
            assert not printed
            continue
        assert printed == keys - ours_only, name  # same layout as the data file, key for key
        for r, c in printed:
            assert not math.isnan(parse_printed(values[name][r][c])), (name, r, c)
    assert values["table3_6"]["Average Reward"]["1.0"] == "25.965"  # exactly as printed


def test_delta_v_is_printed_with_burns_per_agent_and_its_unit_explained(tmp_path):
    for name, table in TABLES.items():
        if any("ΔV" in e.row or "ΔV" in e.column for e in table.entries):
            notes = " ".join(table.notes)
            assert "burns_per_agent" in notes and "m/s" in notes and "no unit" not in notes, name
    t34 = {e.row for e in TABLES["table3_4"].entries}
    assert all(f"{g} | Burns per Agent (ours)" in t34 for g in ("Rendezvous", "Cluster Formation", "Trailing Formation"))
    assert {e.row for e in TABLES["table3_5"].entries if e.column == "ΔV"} >= {
        "Burns per agent, hidden (ours)", "Burns per agent, sharing (ours)"}
    s33, s36 = tmp_path / "t33", tmp_path / "t36"
    make_job(s33, ["env.inclination_deg=0", "seed=0"], fe(1.0))
    make_job(s36, ["env.noise_sigma=[0.1]", "seed=0"], fe(1.0), experiment="table3_6")
    write_report(s33)
    write_report(s36)
    r33, r36 = rows(s33), rows(s36)
    assert float(r33[("ΔV per agent", "0°")]["ours_mean"]) == 0.2  # m/s, beside the thesis's 0.19
    assert float(r33[("Burns per agent (ours)", "0°")]["ours_mean"]) == 1.5
    assert float(r36[("ΔV per agent", "0.1")]["ours_mean"]) == 1.5  # the thesis's row counts burns (19-22)
    assert float(r36[("ΔV per agent [m/s] (ours)", "0.1")]["ours_mean"]) == 0.2


def _episodes(final, start, dist, actions, coll):
    return {"metrics": {"collision_events_per_agent": coll},
            "agents": {"final_goal_distance_m": final, "start_goal_distance_m": start, "distance_m": dist,
                       "actions": actions}}


def test_improvement_metrics_eqs_3_11_3_12():
    start = [[500.0, 500.0], [600.0, 400.0]]
    hidden = _episodes([[100.0, 0.0], [0.0, 0.0]], start, [[1200.0, 1000.0], [1000.0, 1000.0]],
                       [[6, 4], [5, 5]], [1.0, 0.0])
    sharing = _episodes([[0.0, 0.0], [50.0, 50.0]], start, [[1000.0, 1000.0], [1000.0, 1000.0]],
                        [[5, 5], [0, 0]], [0.0, 1.0])
    per = improvement_per_scenario(hidden, sharing)
    assert per["collisions"] == [1.0, -1.0]
    assert per["distance_remaining"] == [100.0 / 1000.0, -100.0 / 1000.0]
    assert per["distance_traveled"] == [200.0 / 2000.0, 0.0]
    assert per["delta_v"][0] == 0.0 and math.isnan(per["delta_v"][1])  # no sharing actions: left out
    other = _episodes(hidden["agents"]["final_goal_distance_m"], [[1.0, 1.0], [1.0, 1.0]],
                      hidden["agents"]["distance_m"], hidden["agents"]["actions"], [0.0, 0.0])
    with pytest.raises(ValueError, match="different scenarios"):
        improvement_per_scenario(other, sharing)


def test_header_names_every_sitting_and_the_cells_wall_time(tmp_path):
    """The report's provenance block: each sitting's command, commit and machine; wall time summed over the
    finished cells; a sweep without sittings says so instead of inventing one."""
    from spacemarl.report.provenance import git_commit, sitting
    sweep = tmp_path / "sweep"
    base = ["+experiment=table3_3", "budget=smoke"]
    make_job(sweep, base + ["env.inclination_deg=0", "seed=0"], {**fe(1.0), "wall_time_s": 1800.0})
    make_job(sweep, base + ["env.inclination_deg=0", "seed=1"], {**fe(2.0), "wall_time_s": 5400.0})
    make_job(sweep, base + ["env.inclination_deg=28", "seed=0"], error="boom")
    md = write_report(sweep)["markdown"]
    assert "Provenance: not recorded" in md and "Wall time: 2.00 h summed over 2 finished cells (longest 1.50 h)" in md
    first = sitting(["+experiment=table3_3", "budget=quick"])
    second = {**sitting(["seed=1", "+experiment=table3_3"]), "commit": "abc123"}
    assert first["command"] == "python -m spacemarl.run +experiment=table3_3 budget=quick"
    assert first["commit"] == git_commit() and first["machine"].startswith(f"{os.cpu_count()} cores")
    (sweep / "sweep_manifest.json").write_text(json.dumps({"experiment": "table3_3", "jobs": [],
                                                           "sittings": [first, second]}))
    md = write_report(sweep)["markdown"]
    assert "Provenance: not recorded" not in md
    assert f"Sitting 1 of 2: `{first['command']}`; commit `{first['commit']}`" in md
    assert "Sitting 2 of 2: `python -m spacemarl.run seed=1 +experiment=table3_3`; commit `abc123`" in md


def test_git_commit_of_a_checkout_and_outside_one(tmp_path):
    import subprocess
    from spacemarl.report.provenance import git_commit
    assert git_commit(tmp_path) == "unknown"
    run = lambda *a: subprocess.run(["git", *a], cwd=tmp_path, check=True, capture_output=True, text=True)  # noqa: E731
    run("init", "-q")
    (tmp_path / "f").write_text("1")
    run("add", "f")
    run("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "x")
    head = run("rev-parse", "HEAD").stdout.strip()
    assert git_commit(tmp_path) == head
    (tmp_path / "f").write_text("2")
    assert git_commit(tmp_path) == head + "-dirty"


def test_publish_copies_the_report_files_only(tmp_path):
    sweep = tmp_path / "sweep"
    base = ["+experiment=table3_3", "budget=smoke"]
    make_job(sweep, base + ["env.inclination_deg=0", "seed=0"], fe(10.0))
    assert report_main([str(sweep), "--quiet", "--publish", str(tmp_path / "docs")]) == 0
    dest = tmp_path / "docs" / "table3_3"
    assert sorted(p.name for p in dest.iterdir()) == ["report.csv", "report.md", "report.png"]
    assert (dest / "report.csv").read_bytes() == (sweep / "report.csv").read_bytes()


def test_a_cell_whose_definition_gives_no_value_is_undefined_not_ok():
    """Table 4.4's percent improvement over a MARL value of 0 is 0 / 0: such a seed is undefined, the cell
    says so (and its status in the CSV), and the seeds that have a value still make the mean."""
    import math

    from spacemarl.report import evaluate_entry
    from spacemarl.report.collect import Job
    from spacemarl.report.tables import Entry

    def job(seed, s):
        return Job([f"seed={seed}"], status="ok", summary={"final_eval": {"success_rate": s}})

    def ratio(jobs):
        s = jobs["x"].summary["final_eval"]["success_rate"]
        return 1.0 / s if s else math.nan

    entry = Entry("2", "S%", {"x": {}}, ratio, "{:.1f}")
    none = evaluate_entry(entry, [job(0, 0.0), job(1, 0.0)])
    assert (none.state, none.text(), none.values) == ("undefined", "undefined", [])
    some = evaluate_entry(entry, [job(0, 0.0), job(1, 0.5)])
    assert some.state == "ok" and some.values == [2.0] and some.text() == "2.0 (1 of 2 seeds defined)"
    failed = evaluate_entry(entry, [Job(["seed=0"], status="failed", summary=None)])
    assert failed.state == "failed"


def test_a_cell_still_running_is_incomplete_not_failed(tmp_path):
    """A job with neither summary nor error (running, or killed) is not a failure: its cell says
    incomplete, in the table, the CSV and the count of unfinished cells; beside a finished seed it is
    partial; beside a failed or missing job it stays failed."""
    sweep = tmp_path / "sweep"
    base = ["+experiment=table3_3", "budget=smoke"]
    make_job(sweep, base + ["env.inclination_deg=0", "seed=0"])  # running
    make_job(sweep, base + ["env.inclination_deg=28", "seed=0"], fe(5.0))
    make_job(sweep, base + ["env.inclination_deg=28", "seed=1"])  # running
    make_job(sweep, base + ["env.inclination_deg=45", "seed=0"])  # running
    make_job(sweep, base + ["env.inclination_deg=45", "seed=1"], error="RuntimeError: boom")
    out = write_report(sweep)
    r = rows(sweep)
    assert r[("Average reward", "0°")]["status"] == "incomplete"
    assert r[("Average reward", "28°")]["status"] == "partial" and float(r[("Average reward", "28°")]["ours_mean"]) == 5.0
    assert r[("Average reward", "45°")]["status"] == "failed"
    md = out["markdown"]
    assert "| incomplete · " in md and "1/2 seeds, 1 incomplete" in md
    assert out["failed_cells"] == sum(1 for v in r.values() if v["status"] in ("incomplete", "partial", "failed"))


def _add_cell_b(sweep: str, ready) -> None:  # a second multirun's start, in another process
    ready.set()
    add_to_manifest(sweep, "table3_3", [["method=b", "seed=0"]], {"started": "b"})


def test_multiruns_starting_at_once_both_land_in_the_manifest(tmp_path):
    """A multirun's manifest update waits while another process holds the sweep's manifest lock (without it,
    two multiruns started into one sweep directory in the same second each wrote back what it had read, and
    one sitting was lost), and later updates add to what it wrote."""
    ctx = multiprocessing.get_context("spawn")
    ready = ctx.Event()
    with file_lock(tmp_path / MANIFEST_LOCK):
        child = ctx.Process(target=_add_cell_b, args=(tmp_path, ready))
        child.start()
        assert ready.wait(120), "the child process did not start"
        time.sleep(0.5)
        assert child.is_alive() and not (tmp_path / "sweep_manifest.json").exists(), \
            "the update did not wait for the lock"
    child.join(60)
    assert child.exitcode == 0
    add_to_manifest(tmp_path, "table3_3", [["method=a", "seed=0"]], {"started": "a"})
    man = read_manifest(tmp_path)
    assert [s["started"] for s in man["sittings"]] == ["b", "a"]
    assert man["jobs"] == [["method=b", "seed=0"], ["method=a", "seed=0"]]


def test_a_rerun_that_dies_is_incomplete_not_the_earlier_sittings_result(tmp_path):
    """A finished cell is run again (a fix, more iterations) and killed before it ends: the report must not show
    the earlier sitting's numbers as this cell's result; they are kept in summary.previous.json."""
    from omegaconf import OmegaConf

    from spacemarl.report.callback import ReportCallback
    from spacemarl.report.collect import collect_jobs
    sweep = tmp_path / "sweep"
    d = make_job(sweep, ["+experiment=table3_3", "budget=smoke", "env.inclination_deg=0", "seed=0"], fe(10.0))
    assert [j.status for j in collect_jobs(sweep)] == ["ok"]
    ReportCallback().on_job_start(OmegaConf.create({"hydra": {"runtime": {"output_dir": str(d)}}}))
    (job,) = collect_jobs(sweep)  # the process is now killed: no summary.json, no error.txt
    assert job.status == "incomplete"
    assert json.loads((d / "summary.previous.json").read_text())["final_eval"]["reward"] == 10.0


def test_a_multiruns_exit_status_counts_its_own_cells_only(tmp_path, capsys):
    """Two sittings share a sweep directory: the one that ends first sees the other's cell unfinished (it may be
    running). That is reported, but only this multirun's own unfinished cells make it exit with status 1."""
    from omegaconf import OmegaConf

    from spacemarl.report.callback import ReportCallback
    sweep = tmp_path / "sweep"
    base = ["+experiment=table3_3", "budget=smoke"]
    make_job(sweep, base + ["env.inclination_deg=0", "seed=0"], fe(10.0))
    make_job(sweep, base + ["env.inclination_deg=90", "seed=0"])  # the other sitting's: no summary yet

    def end_of(inclination):
        cfg = OmegaConf.create({"hydra": {"sweep": {"dir": str(sweep)}, "sweeper": {"params": {}},
                                          "overrides": {"task": base + [f"env.inclination_deg={inclination}",
                                                                        "seed=0"]}}})
        ReportCallback().on_multirun_end(cfg)

    end_of(0)  # its own cell is ok: no exit
    assert "1 cells of" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        end_of(90)
    assert exc.value.code == 1 and "1 of 1 cells did not finish" in capsys.readouterr().err


def test_a_running_cell_is_told_from_a_killed_one_and_cannot_be_run_twice(tmp_path):
    """The job's process holds its run lock from on_job_start to on_job_end. While a (real, separate) process
    holds it, the report says the cell is still running, gives no rerun command for it, and a second
    on_job_start for that cell is refused before it touches the directory. Once that process is killed, the
    cell reads as killed, with a rerun command."""
    from omegaconf import OmegaConf

    from spacemarl.report.callback import ReportCallback
    from spacemarl.report.collect import RUN_LOCK, collect_jobs
    sweep = tmp_path / "sweep"
    base = ["+experiment=table3_3", "budget=smoke"]
    d = make_job(sweep, base + ["env.inclination_deg=0", "seed=0"], fe(10.0))
    make_job(sweep, base + ["env.inclination_deg=28", "seed=0"])  # started before run locks: state unknown
    cfg = OmegaConf.create({"hydra": {"runtime": {"output_dir": str(d)}}})
    child = hold_in_child(d / RUN_LOCK)  # the rerun of this cell, now running in another process
    try:
        (d / "summary.json").rename(d / "summary.previous.json")  # as its on_job_start did
        with pytest.raises(RuntimeError, match="already being run by pid-of-the-child.*resume=true"):
            ReportCallback().on_job_start(cfg)
        assert not (d / "status.json").exists() and (d / "summary.previous.json").exists()
        jobs = {j.path.name: j for j in collect_jobs(sweep)}
        assert jobs[d.name].status == "incomplete" and jobs[d.name].running
        assert jobs[d.name].error == "still running (pid-of-the-child)"
        assert not jobs["env.inclination_deg=28,seed=0"].running
        md = write_report(sweep)["markdown"]
        assert "still running (pid-of-the-child)" in md and "1 cell is still running" in md
        assert "env.inclination_deg=0 " not in md.split("## Rerun", 1)[1]
        assert "env.inclination_deg=28 " in md.split("## Rerun", 1)[1]
    finally:
        child.kill()
        child.wait(30)
    (job,) = [j for j in collect_jobs(sweep) if j.path == d]
    assert not job.running and job.error.startswith("killed or interrupted")
    assert "env.inclination_deg=0 " in write_report(sweep)["markdown"].split("## Rerun", 1)[1]
    cb = ReportCallback()  # now a rerun may start: it holds the lock until its end
    cb.on_job_start(cfg)
    assert lock_holder(d / RUN_LOCK) is None  # (this process's own lock: POSIX locks do not exclude it)
    assert d in cb._run_locks and not cb._run_locks[d].closed
    cb.on_job_end(cfg, JobReturn(status=JobStatus.COMPLETED))
    assert d not in cb._run_locks


def test_on_a_filesystem_without_record_locks_a_cell_still_runs_and_its_state_is_unknown(tmp_path, monkeypatch,
                                                                                          caplog):
    """lockf fails with ENOLCK (an NFS mount without lockd): the job starts with a warning instead of dying, and
    the report says it cannot tell a running cell from a killed one."""
    import errno
    import fcntl

    from omegaconf import OmegaConf

    from spacemarl.report.callback import ReportCallback
    from spacemarl.report.collect import collect_jobs

    def no_locks(*_):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "lockf", no_locks)
    d = make_job(tmp_path, ["+experiment=table3_3", "budget=smoke", "env.inclination_deg=0", "seed=0"])
    ReportCallback().on_job_start(OmegaConf.create({"hydra": {"runtime": {"output_dir": str(d)}}}))
    assert json.loads((d / "status.json").read_text())["status"] == "running"
    assert "cannot lock" in caplog.text and "No locks available" in caplog.text
    (job,) = collect_jobs(tmp_path)
    assert job.status == "incomplete" and not job.running and "or is still running" in job.error
