"""Every chapter 3 experiment end to end at budget=smoke: `python -m spacemarl.run +experiment=<t>`
is a joblib multirun over the table's cells (reduced cell lists where the table is large, one
seed) whose callback writes report.md / report.csv / report.png into the sweep directory."""
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from spacemarl.config import _cores
from spacemarl.report import learning_curves, write_report

ROOT = Path(__file__).resolve().parents[2]


# budget=smoke, lightened further so that all tables fit a few minutes on 2 cores: one PPO
# iteration of 2 epochs (1 ground iteration before transfer), 8 evaluation episodes.
FAST = ["budget.total_frames=1600", "budget.transfer_frames=800", "algorithm.ppo_epochs=2"]


def run_table(name, sweep, *overrides, expect_rc=0, fast=tuple(FAST)):
    cmd = [sys.executable, "-m", "spacemarl.run", f"+experiment={name}", "budget=smoke", *fast,
           f"hydra.sweep.dir={sweep}", *overrides]
    env = dict(os.environ, WANDB_MODE="offline", MPLBACKEND="Agg")
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == expect_rc, proc.stdout[-3000:] + proc.stderr[-5000:]
    for f in ("report.md", "report.csv", "report.png"):
        assert (sweep / f).exists(), f
    return proc


def report_rows(sweep):
    with open(sweep / "report.csv", newline="") as f:
        return list(csv.DictReader(f))


def statuses(sweep, column=None):
    return {r["status"] for r in report_rows(sweep) if column is None or r["column"] == column}


def job_dirs(sweep):
    return sorted(p.parent.parent for p in sweep.glob("*/.hydra/overrides.yaml"))


def job(sweep, *parts):
    """The one job directory whose name (Hydra's override_dirname) holds every ``parts``."""
    found = [d for d in job_dirs(sweep) if all(p.lower() in d.name.lower().split(",") for p in parts)]
    assert len(found) == 1, (parts, [d.name for d in job_dirs(sweep)])
    return found[0]


def test_fig3_3_learning_curves(tmp_path):
    """methods=all: the seven curves of the thesis figure plus QMIX and MATD3, each with a curve and a
    final evaluation (PPO keeps its 10 epochs: algorithm.ppo_epochs is not a key of the off-policy learners)."""
    from spacemarl.config import FIG3_3_METHODS
    sweep = tmp_path / "fig3_3"
    run_table("fig3_3", sweep, "methods=all", fast=("budget.total_frames=1600", "budget.transfer_frames=800"))
    assert len(job_dirs(sweep)) == 9 and statuses(sweep) == {"ok"}
    from spacemarl.report.collect import collect_jobs
    jobs = collect_jobs(sweep)
    for m in FIG3_3_METHODS["all"]:
        x, _, _, k = learning_curves(jobs, {"method": m})
        assert k == 1 and x, m
    x_scratch, *_ = learning_curves(jobs, {"method": "spacemarl"})
    x_transfer, _, _, k = learning_curves(jobs, {"method": "spacemarl_transfer"})
    assert k == 1 and x_transfer[0] > x_scratch[0]  # offset by the ground pre-training frames
    columns = {r["column"] for r in report_rows(sweep)}
    assert {"VDN", "RMADDPG", "DGN", "QMIX", "MATD3", "Global RMAPPO"} <= columns


def test_fig3_3_method_sets_and_bad_values(tmp_path):
    from omegaconf import OmegaConf

    from spacemarl.config import FIG3_3_METHODS, register_resolvers
    register_resolvers()
    thesis = OmegaConf.create({"methods": "", "m": "${spacemarl_fig3_3_methods:${methods}}"})
    assert thesis.m.split(",") == list(FIG3_3_METHODS["thesis"]) and len(FIG3_3_METHODS["thesis"]) == 7
    bad = [sys.executable, "-m", "spacemarl.run", "+experiment=fig3_3", "budget=smoke", "methods=some",
           f"hydra.sweep.dir={tmp_path / 'bad'}"]
    proc = subprocess.run(bad, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "methods='some'" in proc.stdout + proc.stderr
    elsewhere = [sys.executable, "-m", "spacemarl.run", "budget=smoke", "methods=all", f"run_dir={tmp_path / 'x'}"]
    proc = subprocess.run(elsewhere, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "fig3_3 only" in proc.stderr


def test_table3_1_from_the_method_configs(tmp_path):
    """Generated from conf/method/*.yaml; every thesis row agrees, and a changed config changes the table."""
    import shutil

    from spacemarl.report import table3_1
    proc = subprocess.run([sys.executable, "-m", "spacemarl.run", "+experiment=table3_1", f"run_dir={tmp_path}"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(tmp_path / "report.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    listed = [r for r in rows if r["thesis"]]
    assert len(listed) == 12 and all(r["agrees"] == "true" for r in listed)  # 6 thesis rows x 2 columns
    conf = tmp_path / "conf"
    shutil.copytree(ROOT / "spacemarl" / "conf" / "method", conf / "method")
    p = conf / "method" / "vdn.yaml"
    p.write_text(p.read_text().replace("override /info_mode: global", "override /info_mode: local"))
    vdn = {r["method"]: r for r in table3_1.rows(conf)}["vdn"]
    assert (vdn["Information Mode"], vdn["Required Communication Between Satellites"]) == ("Local", "None")


def test_table3_2_train_n_test_m(tmp_path):
    sweep = tmp_path / "t32"
    run_table("table3_2", sweep)
    assert statuses(sweep) == {"ok"}
    s = json.loads((job(sweep, "env.n_agents=5", "seed=0") / "summary.json").read_text())
    assert sorted(s["eval_n_agents"], key=int) == ["3", "5", "10"]
    assert s["eval_n_agents"]["5"]["reward"] == s["final_eval"]["reward"]  # same policy, same scenarios


def test_table3_3_crashed_cell_rerun_alone(tmp_path):
    sweep = tmp_path / "t33"
    run_table("table3_3", sweep, "env.inclination_deg=0,90")
    assert statuses(sweep, "0°") == {"ok"} and statuses(sweep, "90°") == {"ok"} and statuses(sweep, "45°") == {"not run"}
    cell = job(sweep, "env.inclination_deg=90", "seed=0")
    cfg = yaml.safe_load((cell / ".hydra" / "config.yaml").read_text())
    hyd = yaml.safe_load((cell / ".hydra" / "hydra.yaml").read_text())["hydra"]
    assert cfg["threads"] == 1 and cfg["pretrain_dynamics"] == "ground" and cfg["env"]["dynamics"] == "cw_j2"
    assert "joblib" in hyd["launcher"]["_target_"] and hyd["runtime"]["choices"]["hydra/launcher"] == "joblib"
    assert _cores() >= 1 and hyd["launcher"]["n_jobs"] in (_cores(), "${spacemarl_cores:}")
    # the cell's summary is lost after it completed: the report shows it failed
    (cell / "summary.json").unlink()
    write_report(sweep)
    assert statuses(sweep, "90°") == {"failed"} and statuses(sweep, "0°") == {"ok"}
    assert "env.inclination_deg=90" in (sweep / "report.md").read_text().split("Rerun")[-1]
    # killed mid-run (the callback's last word was "running"): incomplete, and listed for a rerun too
    (cell / "status.json").write_text(json.dumps({"status": "running"}))
    write_report(sweep)
    assert statuses(sweep, "90°") == {"incomplete"} and statuses(sweep, "0°") == {"ok"}
    assert "env.inclination_deg=90" in (sweep / "report.md").read_text().split("Rerun")[-1]
    # rerun that cell alone into the same sweep: the report (rewritten by the callback) includes it again
    run_table("table3_3", sweep, "env.inclination_deg=90", "resume=true")
    assert statuses(sweep, "90°") == {"ok"} and statuses(sweep, "0°") == {"ok"}
    manifest = json.loads((sweep / "sweep_manifest.json").read_text())
    assert len(manifest["jobs"]) == 2


def test_table3_4_tasks_by_method(tmp_path):
    sweep = tmp_path / "t34"
    run_table("table3_4", sweep, "setup=cluster,trailing", "method=rmappo_local,spacemarl")
    rows = report_rows(sweep)
    ran = {(r["row"].split(" | ")[0], r["column"]): r["status"] for r in rows}
    assert ran[("Cluster Formation", "Local RMAPPO")] == "ok" and ran[("Trailing Formation", "Space MARL")] == "ok"
    assert ran[("Rendezvous", "Global RMAPPO")] == "not run"
    cfg = yaml.safe_load((job(sweep, "method=spacemarl", "setup=cluster") / ".hydra" / "config.yaml").read_text())
    assert (cfg["env"]["task"], cfg["env"]["n_agents"], cfg["env"]["n_obstacles"]) == ("cluster", 4, 1)


def test_table3_5_goal_sharing_crossing(tmp_path):
    sweep = tmp_path / "t35"
    run_table("table3_5", sweep)
    assert statuses(sweep) == {"ok"}
    a = json.loads((job(sweep, "env.goal_sharing=true") / "eval_episodes.json").read_text())
    b = json.loads((job(sweep, "env.goal_sharing=false") / "eval_episodes.json").read_text())
    assert a["agents"]["start_goal_distance_m"] == b["agents"]["start_goal_distance_m"]  # same scenarios


def test_table3_6_noise_and_a_failed_cell(tmp_path):
    sweep = tmp_path / "t36"
    proc = run_table("table3_6", sweep, "env.noise_sigma=[0.1],[-1.0]", expect_rc=1)
    assert "did not finish" in proc.stderr
    assert statuses(sweep, "0.1") == {"ok"}
    bad = job(sweep, "env.noise_sigma=[-1.0]")
    assert "noise_sigma" in (bad / "error.txt").read_text()
    md = (sweep / "report.md").read_text()
    assert "**FAILED**" in md and "env.noise_sigma=[-1.0]" in md


def test_table3_7_per_class(tmp_path):
    sweep = tmp_path / "t37"
    run_table("table3_7", sweep, "env.noise_sigma=[1.0]")
    assert statuses(sweep, "Different Entity Types σ = 1") == {"ok"}
    assert statuses(sweep, "Same Entity Types σ = 1") == {"ok"}
    s = json.loads((job(sweep, "env.noise_agent_type=true") / "summary.json").read_text())
    assert s["detail"]["per_class"]["noisy"]["count"] == 1 and s["detail"]["per_class"]["clean"]["count"] == 2


def test_tableA_3_two_noisy(tmp_path):
    sweep = tmp_path / "tA3"
    run_table("tableA_3", sweep)
    assert statuses(sweep) == {"ok"}
    s = json.loads((job_dirs(sweep)[0] / "summary.json").read_text())
    assert s["detail"]["noise_sigma"] == [0.5, 1.0]


@pytest.mark.parametrize("sweep_file", sorted((ROOT / "sweeps").glob("*.yaml")), ids=lambda p: p.stem)
def test_wandb_sweep_files_compose(sweep_file):
    """The W&B agent's command (its own macro expansion) composes a valid run config for every value."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from spacemarl.config import RunConfig, validate
    from spacemarl.run import CONF_DIR
    spec = yaml.safe_load(sweep_file.read_text())
    assert spec["method"] == "grid" and f"+experiment={sweep_file.stem}" in spec["command"]
    assert "hydra.mode=RUN" in spec["command"] and "${args_no_hyphens}" in spec["command"]
    params = spec["parameters"]
    combos = [{k: (v["values"][i % len(v["values"])] if "values" in v else v["value"]) for k, v in params.items()}
              for i in range(max(len(v.get("values", [0])) for v in params.values()))]
    from wandb.sdk.launch.sweeps.utils import create_sweep_command_args
    for combo in combos:
        args = create_sweep_command_args({"args": {k: {"value": v} for k, v in combo.items()}})["args_no_hyphens"]
        overrides = [c for c in spec["command"] if "=" in c and not c.startswith("hydra.")] + args
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            cfg = compose(config_name="config", overrides=overrides)
        obj = OmegaConf.to_object(cfg)
        assert isinstance(obj, RunConfig) and obj.experiment == sweep_file.stem
        validate(obj)


# Chapter 4 (env=async_satellite): 25-step episodes instead of 125, to keep the smoke runs short.
CH4_FAST = (*FAST, "env.episode_length=25")


def test_table4_1_and_4_5_async_experiments(tmp_path):
    sweep = tmp_path / "t41"
    run_table("table4_1", sweep, fast=CH4_FAST)
    assert statuses(sweep) == {"ok"}
    cfg = yaml.safe_load((job(sweep, "method=spacemarl") / ".hydra" / "config.yaml").read_text())
    ours = yaml.safe_load((job(sweep, "method=asynccomarl") / ".hydra" / "config.yaml").read_text())
    assert (cfg["env"]["mu_max"], cfg["env"]["n_agents"], cfg["algorithm"]["name"]) == (5, 3, "spacemarl")
    assert (ours["algorithm"]["name"], ours["model"]["actor_sharing"], ours["model"]["critic_own_observation"]) == \
        ("asynccomarl", "individual", True)
    sweep = tmp_path / "t45"
    run_table("table4_5", sweep, "reward=repeated,single_active", fast=CH4_FAST)
    ran = {r["row"]: r["status"] for r in report_rows(sweep) if r["column"] == "S%"}
    assert ran == {"Repeated": "ok", "Piecewise": "not run", "Single": "not run", "Single + Active": "ok"}
    env = yaml.safe_load((job(sweep, "reward=repeated") / ".hydra" / "config.yaml").read_text())["env"]
    assert (env["reward_variant"], env["share"]) == ("repeated", "team")


def test_table4_2_and_4_4_cells(tmp_path):
    sweep = tmp_path / "t42"
    run_table("table4_2", sweep, "env.n_agents=3", "method=asyncmappo", fast=CH4_FAST)  # asynccomarl: table4_1
    ran = {r["row"]: r["status"] for r in report_rows(sweep) if r["column"] == "S%"}
    assert ran["N = 3 | asyncMAPPO"] == "ok" and ran["N = 3 | AsyncCoMARL"] == ran["N = 10 | asyncMAPPO"] == "not run"
    sweep = tmp_path / "t44"
    run_table("table4_4", sweep, "env.max_active=2", "env.n_agents=4", fast=CH4_FAST)
    rows = {(r["row"], r["column"]): r["status"] for r in report_rows(sweep)}
    assert rows[("2", "# col")] in ("ok", "failed", "undefined") and rows[("3", "S%")] == "not run"
    marl = yaml.safe_load((job(sweep, "method=asynccomarl_marl") / ".hydra" / "config.yaml").read_text())
    assert (marl["model"]["graph_encoder"], marl["env"]["max_active"]) == ("mean", 2)


def test_table4_3_rover_tower(tmp_path):
    sweep = tmp_path / "t43"
    run_table("table4_3", sweep, fast=("budget.total_frames=2000", "env.episode_length=25"))
    assert statuses(sweep) == {"ok"}
    cells = {}
    for d in job_dirs(sweep):
        cfg = yaml.safe_load((d / ".hydra" / "config.yaml").read_text())
        cells[cfg["algorithm"]["name"]] = (cfg["env"]["mode"], cfg["env"]["groups"], cfg["env"]["info_mode"],
                                           cfg["model"]["actor_sharing"])
    assert cells["asynccomarl"] == ("async", "single", "graph", "shared")  # one network for both classes
    assert cells["asyncmappo"] == ("async", "single", "local", "shared")
    assert cells["maac"][:3] == ("async", "classes", "local")  # one network per class (thesis 714)
    assert cells["transfqmix"][:3] == ("async", "single", "graph")
    rows = {(r["row"], r["column"]) for r in report_rows(sweep)}
    assert ("AsyncCoMARL", "S%") in rows and not any(c == "#col" for _, c in rows)


@pytest.mark.parametrize("table", ["table4_2", "table4_3"])
def test_chapter4_tables_sweep_every_reported_method_and_each_composes(table):
    """The sweep's method list is the report's (same methods, same order), and every method composes a
    valid run config of the table (no training: the smoke runs above train a few of them)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from spacemarl.config import RunConfig, validate
    from spacemarl.report.tables import TABLE4_2_METHODS, TABLE4_3_METHODS
    from spacemarl.run import CONF_DIR
    reported = [m for m, _ in (TABLE4_2_METHODS if table == "table4_2" else TABLE4_3_METHODS)]
    swept = yaml.safe_load((ROOT / "spacemarl" / "conf" / "experiment" / f"{table}.yaml").read_text())
    assert swept["hydra"]["sweeper"]["params"]["method"].split(",") == reported
    for m in reported:
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            cfg = compose(config_name="config", overrides=[f"+experiment={table}", f"method={m}", "budget=quick"])
        obj = validate(OmegaConf.to_object(cfg))
        assert isinstance(obj, RunConfig) and obj.experiment == table
        assert obj.algorithm.name == m.removesuffix("_rover"), m
