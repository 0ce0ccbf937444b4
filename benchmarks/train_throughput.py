"""End-to-end training throughput (collection + PPO updates), env steps per second.

Runs a few iterations of spacemarl (graph) and rmappo (MLP, global observations) at N = 3 and
N = 10 with the budget's defaults, and prints frames/s and the split between collection and
updates. Usage: python benchmarks/train_throughput.py [--iterations 3] [--epochs 10]
"""
from __future__ import annotations

import argparse
import resource
import tempfile
import time

import torch

from spacemarl.algorithms.mappo import MAPPOConfig
from spacemarl.config import BudgetConfig, LoggerConfig, ModelConfig, RunConfig, validate
from spacemarl.envs import EnvConfig
from spacemarl.training.experiment import Experiment
from spacemarl.training.rollout import collect
from spacemarl.utils.allocator import tune_allocator


def measure(algorithm: str, n_agents: int, iterations: int, epochs: int, num_envs: int) -> tuple[float, float, float]:
    model, info = ("graph", "graph") if algorithm == "spacemarl" else ("mlp", "global")
    cfg = validate(RunConfig(env=EnvConfig(n_agents=n_agents, info_mode=info),
                             algorithm=MAPPOConfig(name=algorithm, ppo_epochs=epochs),
                             model=ModelConfig(name=model), budget=BudgetConfig(num_envs=num_envs),
                             logger=LoggerConfig(backends=[], progress_bar=False), run_dir=tempfile.mkdtemp()))
    ex = Experiment(cfg)
    algo = ex.algorithm
    t_collect = t_update = 0.0
    for k in range(iterations + 1):
        t0 = time.perf_counter()
        data = collect(ex.env, algo.collection_policy(), ex.episodes_per_iter, algo.stored_keys)
        t1 = time.perf_counter()
        algo.update(data)
        t2 = time.perf_counter()
        if k > 0:  # the first iteration warms up
            t_collect += t1 - t0
            t_update += t2 - t1
    frames = iterations * ex.frames_per_iter
    return frames / (t_collect + t_update), frames / t_collect, frames / t_update


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--num-envs", type=int, default=64)
    args = ap.parse_args()
    tune_allocator()
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, worlds {args.num_envs}, "
          f"PPO epochs {args.epochs}, rollout 2 episodes/iteration")
    print(f"{'algorithm':<11}{'N':>3}{'end-to-end steps/s':>20}{'collect steps/s':>17}{'update steps/s':>16}")
    for algorithm in ("spacemarl", "rmappo"):
        for n in (3, 10):
            e2e, col, upd = measure(algorithm, n, args.iterations, args.epochs, args.num_envs)
            print(f"{algorithm:<11}{n:>3}{e2e:>20.0f}{col:>17.0f}{upd:>16.0f}", flush=True)
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
