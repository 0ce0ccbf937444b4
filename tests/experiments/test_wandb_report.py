"""The W&B report builder (spacemarl.report.wandb_report) against the files of an offline smoke multirun."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import types
from pathlib import Path

import pytest

from spacemarl.report.wandb_report import WandbFileError, find_runs, main, read_records, report_spec

ROOT = Path(__file__).resolve().parents[2]


def smoke_sweep(tmp_path: Path) -> Path:
    """Table 3.5 (2 cells, 1 seed, 2 PPO iterations each) logged to csv and W&B, offline."""
    sweep = tmp_path / "t35"
    cmd = [sys.executable, "-m", "spacemarl.run", "+experiment=table3_5", "budget=smoke", "budget.total_frames=3200",
           "algorithm.ppo_epochs=2", "logger.backends=[csv,wandb]", f"hydra.sweep.dir={sweep}"]
    env = dict(os.environ, WANDB_MODE="offline", MPLBACKEND="Agg")
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return sweep


def test_wandb_report_of_an_offline_smoke_multirun(tmp_path, monkeypatch):
    """One multirun (the slow part), then: its runs read back, the report spec, the W&B Report object."""
    sweep = smoke_sweep(tmp_path)
    check_runs(sweep)
    check_spec_and_command(sweep)
    check_report_model(sweep, monkeypatch)


def check_runs(sweep):
    runs = find_runs(sweep)
    assert len(runs) == 2 and {r.config["phase"] for r in runs} == {"train"}
    assert {r.cell for r in runs} == {"algorithm.ppo_epochs=2,env.goal_sharing=True",
                                      "algorithm.ppo_epochs=2,env.goal_sharing=False"}
    for r in runs:
        assert r.config["sweep_dir"] == str(sweep.resolve()) and r.project == "spacemarl" and r.group == "table3_5"
        assert [row["frames"] for row in r.history] == [1600, 3200]  # one history row per PPO iteration
        assert "eval/reward" in r.history[-1] and r.name.endswith("seed=0")
        csv_rows = (r.path.parents[1] / "metrics.csv").read_text().splitlines()
        assert len(csv_rows) == 3  # the csv logger saw the same two iterations


def check_spec_and_command(sweep):
    assert main([str(sweep)]) == 0
    spec = json.loads((sweep / "wandb_report.json").read_text())
    assert spec == json.loads(json.dumps(report_spec(sweep)))
    assert spec["groupby"] == "config.cell" and spec["x"] == "frames" and len(spec["cells"]) == 2
    assert {"train/reward", "eval/reward", "eval/success_rate"} <= {p["y"] for p in spec["panels"]}
    assert spec["filters"] == {"sweep_dir": str(sweep.resolve()), "phase": "train"}
    md = spec["table_markdown"]
    assert md.startswith("# Table 3.5") and "*" in md and "## Cells" not in md  # ours · *thesis* per cell
    assert main([str(sweep), "--save"]) == 2  # --save needs --entity


def check_report_model(sweep, monkeypatch):
    """The Report object that --save uploads, built without a W&B account (its two look-ups stubbed)."""
    try:
        import wandb_workspaces  # noqa: F401
    except ImportError:
        pytest.skip("wandb-workspaces (the [wandb] extra) is not installed")
    import wandb_workspaces.reports.v2.interface as wi

    from spacemarl.report.wandb_report import to_wandb_report
    monkeypatch.setattr(wi, "_get_api", lambda: types.SimpleNamespace(default_entity="someone"))
    monkeypatch.setattr(wi, "execute_graphql", lambda *a, **k: {"project": {"internalId": "UHJvamVjdDox"}})
    spec = report_spec(sweep)
    model = json.loads(to_wandb_report(spec, "someone")._to_model().model_dump_json(by_alias=True))
    text = json.dumps(model)
    grid = next(b for b in model["spec"]["blocks"] if b["type"] == "panel-grid")
    runset = grid["metadata"]["runSets"][0]
    assert runset["project"] == {"name": "spacemarl", "entityName": "someone", "id": "UHJvamVjdDox"}
    assert {(f["key"]["name"], f["value"]) for f in runset["filters"]["filters"]} == \
        {("sweep_dir", str(sweep.resolve())), ("phase", "train")}
    assert runset["grouping"] == [{"section": "config", "name": "cell.value"}]
    assert "train/reward" in text and "eval/success_rate" in text and "Table 3.5" in text


def test_bad_run_files_are_clear_errors(tmp_path):
    bad = tmp_path / "run-x.wandb"
    bad.write_bytes(b"not a wandb file")
    with pytest.raises(WandbFileError, match="not a W&B run file"):
        list(read_records(bad))
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no W&B runs under .*logger.backends=\\[csv,wandb\\]"):
        report_spec(tmp_path / "empty")
