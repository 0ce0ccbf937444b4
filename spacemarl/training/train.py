"""Training entry: build the learner named by the config and run it (or evaluate the random baseline)."""
from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import torch

from spacemarl.config import RunConfig
from spacemarl.training.evaluation import evaluate, format_table
from spacemarl.training.policy import RandomPolicy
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
    if cfg.algorithm.name == "random":
        final = evaluate(RandomPolicy(seed=cfg.seed), cfg.env, cfg.budget.eval_episodes, cfg.eval_seed, cfg.device)
        frames = 0
    else:
        from spacemarl.algorithms import run_algorithm
        pre = {}
        if cfg.pretrain_dynamics:
            pre_cfg = replace(cfg, env=replace(cfg.env, dynamics=cfg.pretrain_dynamics), pretrain_dynamics="",
                              budget=replace(cfg.budget, total_frames=cfg.budget.transfer_frames),
                              run_dir=str(run_dir / "pretrain"))
            pre_eval, pre_frames = run_algorithm(pre_cfg)
            pre = {"pretrain": {"dynamics": cfg.pretrain_dynamics, "frames": pre_frames, "final_eval": pre_eval}}
            cfg = replace(cfg, init_from=str(run_dir / "pretrain" / "checkpoint.pt"))
        final, frames = run_algorithm(cfg)
    summary = {"final_eval": final, "wall_time_s": time.time() - start, "frames": frames,
               "algorithm": cfg.algorithm.name, "experiment": cfg.experiment, "seed": cfg.seed}
    if cfg.algorithm.name != "random":
        summary.update(pre)
    if cfg.eval_n_agents or cfg.eval_detail:
        summary.update(_extra_evaluations(cfg, run_dir))
    atomic_write_json(run_dir / "summary.json", summary)
    print(format_table(final, title=f"{cfg.algorithm.name} on {cfg.env.dynamics}/{cfg.env.task}, "
                                    f"N={cfg.env.n_agents}, M={cfg.env.n_obstacles}"))
    print(f"summary: {run_dir / 'summary.json'}")
    return summary


def _extra_evaluations(cfg: RunConfig, run_dir: Path) -> dict:
    """The trained policy at other team sizes (``eval_n_agents``) and per-agent detail (``eval_detail``)."""
    from spacemarl.training.extra_eval import evaluate_detailed, policy_from_run, team_config
    out: dict = {}
    b = cfg.budget
    if cfg.eval_n_agents:
        out["eval_n_agents"] = {}
        for m in cfg.eval_n_agents:
            policy = policy_from_run(run_dir, cfg.algorithm.name, m, cfg.seed)
            out["eval_n_agents"][str(m)] = evaluate(policy, team_config(cfg.env, m), b.eval_episodes, cfg.eval_seed,
                                                    cfg.device)
    if cfg.eval_detail:
        policy = policy_from_run(run_dir, cfg.algorithm.name, cfg.env.n_agents, cfg.seed)
        detail, rows = evaluate_detailed(policy, cfg.env, b.eval_episodes, cfg.eval_seed, cfg.device)
        atomic_write_json(run_dir / "eval_episodes.json", rows)
        out["detail"] = detail
    return out
