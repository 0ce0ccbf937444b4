"""The Hydra launchers of spacemarl/conf/hydra/launcher/ (hydra_plugins.spacemarl_launchers).

submitit_local and a local Ray run the same 2-cell smoke multirun (Table 3.6 with one good and one
bad noise value) and the report is built from their outputs, the bad cell FAILED with a rerun command
that names the launcher; submitit_slurm is checked up to the sbatch script it would submit (no Slurm
here); a cell whose worker dies outside Python is recorded as FAILED and the others' results kept.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from spacemarl.report import write_report

ROOT = Path(__file__).resolve().parents[2]
LAUNCHER_DIR = ROOT / "spacemarl" / "conf" / "hydra" / "launcher"
FAST = ["budget.total_frames=1600", "algorithm.ppo_epochs=2"]
CELLS = "env.noise_sigma=[0.1],[-1.0]"  # the second is out of range: that cell fails with a ConfigError

pytest.importorskip("submitit")


def run_smoke(sweep: Path, *launcher: str, timeout: int = 420) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "spacemarl.run", "+experiment=table3_6", "budget=smoke", *FAST, CELLS,
           f"hydra.sweep.dir={sweep}", *launcher]
    env = dict(os.environ, WANDB_MODE="offline", MPLBACKEND="Agg", RAY_USAGE_STATS_ENABLED="0")
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 1, proc.stdout[-3000:] + proc.stderr[-5000:]  # 1: a cell did not finish
    assert "1 of 2 cells did not finish" in proc.stderr, proc.stderr[-3000:]
    return proc


def check_report(sweep: Path, launcher: str) -> None:
    import csv
    with open(sweep / "report.csv", newline="") as f:
        rows = {r["column"]: r["status"] for r in csv.DictReader(f)}
    assert rows["0.1"] == "ok" and rows["0.2"] == "not run"
    md = (sweep / "report.md").read_text()
    assert "**FAILED**" in md and "noise_sigma" in md
    rerun = md.split("## Rerun")[-1]
    assert "'env.noise_sigma=[-1.0]'" in rerun and f"hydra/launcher={launcher}" in rerun
    assert f"hydra.sweep.dir={sweep}" in rerun
    bad = next(sweep.glob("*noise_sigma=[[]-1.0[]]*"))
    assert "noise_sigma" in (bad / "error.txt").read_text()
    good = next(sweep.glob("*noise_sigma=[[]0.1[]]*"))
    assert (good / "summary.json").exists() and '"completed"' in (good / "status.json").read_text()
    # the report is rebuilt from the files alone (as after a cluster sweep whose driver was stopped)
    for f in ("report.md", "report.csv", "report.png"):
        (sweep / f).unlink()
    out = write_report(sweep)
    assert out["jobs"] == 2 and out["failed_jobs"] == 1 and (sweep / "report.png").exists()


def test_submitit_local_smoke_multirun(tmp_path):
    sweep = tmp_path / "sub"
    run_smoke(sweep, "hydra/launcher=submitit_local")
    check_report(sweep, "submitit_local")
    logs = list((sweep / ".submitit").glob("*/*_log.out"))
    assert len(logs) == 2  # one submitit job per cell, each with its log
    hyd = yaml.safe_load(next(sweep.glob("*noise_sigma=[[]0.1[]]*/.hydra/hydra.yaml")).read_text())["hydra"]
    assert hyd["launcher"]["_target_"] == "hydra_plugins.spacemarl_launchers.SubmititLocalLauncher"


@pytest.mark.slow
def test_ray_local_cluster_smoke_multirun(tmp_path):
    pytest.importorskip("ray")
    pytest.importorskip("hydra_plugins.hydra_ray_launcher")
    sweep = tmp_path / "ray"
    proc = run_smoke(sweep, "hydra/launcher=ray", "hydra.launcher.ray.init.num_cpus=2",
                     "hydra.launcher.ray.init._node_ip_address=127.0.0.1",
                     "hydra.launcher.ray.init.include_dashboard=false")
    check_report(sweep, "ray")
    assert "ray.init(" in proc.stderr + proc.stdout and "_node_ip_address='127.0.0.1'" in proc.stderr + proc.stdout


# ---------------------------------------------------------------- Slurm, up to the sbatch script
def _slurm_example() -> list[str]:
    """The command documented in submitit_slurm.yaml (its comment lines), as overrides."""
    text = (LAUNCHER_DIR / "submitit_slurm.yaml").read_text()
    m = re.search(r"#\s+python -m spacemarl.run (.*?)\n#\s*A GPU", text, re.S)
    assert m, "submitit_slurm.yaml documents no example command"
    words = " ".join(line.lstrip("# ").rstrip("\\ ") for line in m.group(1).splitlines()).split()
    return [w for w in words if "=" in w]


def _compose(overrides: list[str]):
    from hydra import compose, initialize_config_dir

    import spacemarl.run  # noqa: F401 - registers the configs and the launchers
    from spacemarl.run import CONF_DIR
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose(config_name="config", overrides=overrides, return_hydra_config=True)


def test_slurm_example_is_one_job_array_of_table3_3_thesis(tmp_path, monkeypatch):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    fake = tmp_path / "bin"  # submitit makes a Slurm executor only where `srun` exists
    fake.mkdir()
    (fake / "srun").write_text("#!/bin/sh\nexit 1\n")
    (fake / "srun").chmod(0o755)
    monkeypatch.setenv("PATH", f"{fake}{os.pathsep}{os.environ['PATH']}")
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf
    from submitit.slurm.slurm import _make_sbatch_string

    from hydra_plugins.spacemarl_launchers import SubmititSlurmLauncher
    from spacemarl.report.callback import sweep_jobs
    example = _slurm_example()
    assert {"+experiment=table3_3", "budget=thesis", "seeds=5", "hydra/launcher=submitit_slurm"} <= set(example)
    overrides = [o for o in example if not o.startswith("hydra.sweep.dir=")] + [f"hydra.sweep.dir={tmp_path}"]
    cfg = _compose(overrides)
    HydraConfig.instance().set_config(cfg)
    assert cfg.hydra.launcher._target_ == "hydra_plugins.spacemarl_launchers.SubmititSlurmLauncher"
    jobs = sweep_jobs(cfg)
    assert len(jobs) == 8 * 5  # 8 inclinations x 5 seeds
    params = OmegaConf.to_container(cfg.hydra.launcher, resolve=True)
    params.pop("_target_")
    launcher = SubmititSlurmLauncher(**params)
    ex = launcher.make_executor()
    sb = _make_sbatch_string(command="python -u -m submitit.core._submit " + str(tmp_path), folder=tmp_path,
                             map_count=len(jobs), **ex._executor.parameters)
    assert "#SBATCH --array=0-39%40" in sb
    assert "#SBATCH --partition=cpu" in sb and "#SBATCH --time=720" in sb and "#SBATCH --cpus-per-task=1" in sb
    assert "#SBATCH --job-name=table3_3" in sb
    # a GPU per task and another partition are plain overrides
    cfg = _compose(overrides + ["hydra.launcher.gpus_per_task=1", "hydra.launcher.partition=gpu"])
    params = OmegaConf.to_container(cfg.hydra.launcher, resolve=True)
    params.pop("_target_")
    sb = _make_sbatch_string(command="x", folder=tmp_path, map_count=40,
                             **SubmititSlurmLauncher(**params).make_executor()._executor.parameters)
    assert "#SBATCH --gpus-per-task=1" in sb and "#SBATCH --partition=gpu" in sb


def test_launcher_configs_compose_and_missing_extra_is_clear():
    from hydra_plugins.spacemarl_launchers import RayLauncher, require
    for name in ("submitit_slurm", "submitit_local", "ray", "joblib"):
        cfg = _compose(["+experiment=table3_3", f"hydra/launcher={name}"])
        assert cfg.hydra.runtime.choices["hydra/launcher"] == name
        assert "n_jobs" not in cfg.hydra.launcher or name == "joblib"
    with pytest.raises(ImportError, match=r"hydra/launcher=ray needs the 'ray' extra .*pip install 'spacemarl\[ray\]'"):
        require("no_such_module_spacemarl", "ray", "ray")
    pytest.importorskip("hydra_plugins.hydra_ray_launcher")
    local = RayLauncher(ray={"init": {"address": None, "num_cpus": 2, "include_dashboard": False, "num_gpus": None}})
    assert local.ray_init_kwargs() == {"num_cpus": 2, "include_dashboard": False}
    remote = RayLauncher(ray={"init": {"address": "auto", "num_cpus": 2, "_node_ip_address": "127.0.0.1",
                                       "object_store_memory": 10**8, "namespace": "x"}})
    assert remote.ray_init_kwargs() == {"address": "auto", "namespace": "x"}


# ---------------------------------------------------------------- a worker that dies outside Python
def test_lost_cell_is_failed_with_its_rerun_command(tmp_path):
    """What a launcher does when Slurm or Ray kills a cell: error.txt in the cell's directory, the sweep goes on."""
    from hydra._internal.callbacks import Callbacks
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra._internal.utils import create_config_search_path
    from hydra.core.utils import JobStatus
    from hydra.types import HydraContext, RunMode

    import spacemarl.run  # noqa: F401
    from hydra_plugins.spacemarl_launchers import SubmititLocalLauncher
    from spacemarl.run import CONF_DIR
    loader = ConfigLoaderImpl(config_search_path=create_config_search_path(CONF_DIR))
    cfg = loader.load_configuration("config", ["+experiment=table3_6", "budget=smoke", CELLS,
                                               f"hydra.sweep.dir={tmp_path}", "hydra/launcher=submitit_local"],
                                    run_mode=RunMode.MULTIRUN)
    from omegaconf import OmegaConf
    params = OmegaConf.to_container(cfg.hydra.launcher, resolve=False)
    params.pop("_target_")
    launcher = SubmititLocalLauncher(**params)
    launcher.setup(hydra_context=HydraContext(config_loader=loader, callbacks=Callbacks(cfg)), task_function=print,
                   config=cfg)
    from spacemarl.report.callback import sweep_jobs
    jobs = sweep_jobs(cfg)  # what the sweeper hands the launcher
    assert len(jobs) == 2 and "+experiment=table3_6" in jobs[0]
    OmegaConf.save(cfg, tmp_path / "multirun.yaml")  # as the sweeper does
    ret = launcher.failed(jobs[0], RuntimeError("slurm: DUE TO TIME LIMIT"), "log tail")
    assert ret.status == JobStatus.COMPLETED and ret.return_value["failed"]  # keep_going: the sweep goes on
    cell = next(tmp_path.glob("*noise_sigma=[[]0.1[]]*"))
    assert "DUE TO TIME LIMIT" in (cell / "error.txt").read_text() and "log tail" in (cell / "error.txt").read_text()
    out = write_report(tmp_path)
    assert out["failed_jobs"] == 1
    md = (tmp_path / "report.md").read_text()
    assert "**FAILED**" in md and "hydra/launcher=submitit_local" in md.split("## Rerun")[-1]
