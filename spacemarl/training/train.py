"""Training entry: build the learner named by the config and run it (or evaluate the random baseline)."""
from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import torch

from spacemarl.config import RunConfig
from spacemarl.training.evaluation import evaluate, format_table
from spacemarl.training.experiment import Experiment
from spacemarl.utils.allocator import tune_allocator
from spacemarl.utils.io import atomic_write_json


def train(cfg: RunConfig) -> dict:
    """Run ``cfg`` and return the final summary (also written to ``run_dir/summary.json``)."""
    tune_allocator()
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    start = time.time()
    pre, pre_restored = {}, 0.0
    if cfg.pretrain_dynamics:
        pre_cfg = replace(cfg, env=replace(cfg.env, dynamics=cfg.pretrain_dynamics), pretrain_dynamics="",
                          budget=replace(cfg.budget, total_frames=cfg.budget.transfer_frames),
                          run_dir=str(run_dir / "pretrain"))
        pretraining = Experiment(pre_cfg)
        pre_eval, pre_frames = pretraining.run()
        pre_restored = pretraining.restored_wall
        pre = {"pretrain": {"dynamics": cfg.pretrain_dynamics, "frames": pre_frames, "final_eval": pre_eval}}
        cfg = replace(cfg, init_from=str(run_dir / "pretrain" / "checkpoint.pt"))
    experiment = Experiment(cfg)
    final, frames = experiment.run()
    # a resumed run's wall time: this process's plus the sittings' before it, up to their last checkpoints (the
    # pre-training's too: it may have finished in an earlier sitting)
    wall = time.time() - start + experiment.restored_wall + pre_restored
    summary = {"final_eval": final, "wall_time_s": wall, "frames": frames,
               "algorithm": cfg.algorithm.name, "experiment": cfg.experiment, "seed": cfg.seed, **pre}
    if cfg.eval_n_agents or cfg.eval_detail:
        summary.update(_extra_evaluations(cfg, run_dir, experiment))
    atomic_write_json(run_dir / "summary.json", summary)
    print(format_table(final, experiment.env.metric_names,
                       title=f"{cfg.algorithm.name} on {cfg.env.describe()}"))
    print(f"summary: {run_dir / 'summary.json'}")
    return summary


def _extra_evaluations(cfg: RunConfig, run_dir: Path, experiment: Experiment) -> dict:
    """The trained policy at other team sizes (``eval_n_agents``) and per-agent detail (``eval_detail``)."""
    from spacemarl.training.extra_eval import evaluate_detailed, policy_for_team, team_config
    out: dict = {}
    b = cfg.budget
    if cfg.eval_n_agents:
        out["eval_n_agents"] = {}
        for m in cfg.eval_n_agents:
            policy = policy_for_team(experiment.algorithm, team_config(cfg.env, m), cfg.device)
            out["eval_n_agents"][str(m)] = evaluate(policy, team_config(cfg.env, m), b.eval_episodes, cfg.eval_seed,
                                                    cfg.device)
    if cfg.eval_detail:
        policy = experiment.algorithm.eval_policy()
        detail, rows = evaluate_detailed(policy, cfg.env, b.eval_episodes, cfg.eval_seed, cfg.device)
        atomic_write_json(run_dir / "eval_episodes.json", rows)
        out["detail"] = detail
    return out
