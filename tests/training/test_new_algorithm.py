"""An algorithm is one module plus one config: drop both into a copy of the package and run it."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import spacemarl

PLUGIN = Path(__file__).parent / "plugin"


def test_a_new_algorithm_is_one_module_and_one_config(tmp_path):
    pkg = tmp_path / "spacemarl"
    shutil.copytree(Path(spacemarl.__file__).parent, pkg, ignore=shutil.ignore_patterns("__pycache__", "*.nbi",
                                                                                        "*.nbc"))
    shutil.copy(PLUGIN / "bandit.py", pkg / "algorithms" / "bandit.py")
    shutil.copy(PLUGIN / "bandit.yaml", pkg / "conf" / "algorithm" / "bandit.yaml")
    run_dir = tmp_path / "run"
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    cmd = [sys.executable, "-c", "import sys, spacemarl.run as r; assert r.__file__.startswith(sys.argv[1]); "
           "sys.argv = ['run'] + sys.argv[2:]; r.main()", str(tmp_path), "algorithm=bandit", "budget=smoke",
           f"run_dir={run_dir}", "logger.progress_bar=false", "algorithm.lr=0.05"]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["algorithm"] == "bandit" and summary["frames"] > 0
    assert 0.0 <= summary["final_eval"]["success_rate"] <= 1.0
    assert (run_dir / "checkpoint.pt").exists() and (run_dir / "metrics.csv").exists()
    # its own settings are checked like every other algorithm's
    bad = subprocess.run(cmd[:-1] + ["algorithm.ppo_epochs=3"], env=env, capture_output=True, text=True,
                         cwd=tmp_path, timeout=600)
    assert bad.returncode != 0 and "ppo_epochs" in bad.stderr
