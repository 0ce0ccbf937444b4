"""Where one training iteration's time goes: the torch profiler's operator table for one iteration
(collection + update) of a learner as ``benchmarks/train_throughput.py`` builds it (issue 16: profile
first). After one warm-up iteration, prints the collection and update seconds, env steps/s, and the
``--rows`` operators with the most self CPU time.

Usage: python benchmarks/profile_update.py [--algorithm spacemarl] [--agents 3] [--num-envs 128]
       [--epochs 10] [--threads 1] [--rows 25] [--path old|fast|new]
"""
from __future__ import annotations

import argparse
import os
import sys

import torch
from torch.profiler import ProfilerActivity, profile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from train_throughput import PATHS, PPO, experiment, iteration  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algorithm", default="spacemarl", choices=list(PPO))
    ap.add_argument("--agents", type=int, default=3)
    ap.add_argument("--num-envs", type=int, default=128)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--rows", type=int, default=25)
    ap.add_argument("--path", default="new", choices=list(PATHS),
                    help="update path (train_throughput.PATHS): old = before the fast paths, new = the default")
    args = ap.parse_args()
    if args.threads < 1:
        ap.error(f"--threads={args.threads} must be >= 1")
    torch.set_num_threads(args.threads)
    ex = experiment(args.algorithm, args.agents, args.epochs, args.num_envs, args.path)
    iteration(ex)  # warm-up: kernels compile, the allocator settles
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        collect_s, update_s = iteration(ex)
    frames = ex.frames_per_iter
    print(f"{args.algorithm} ({args.path} path) N={args.agents}, {args.num_envs} worlds, {args.epochs} epochs, {args.threads} thread(s): "
          f"collect {collect_s:.2f} s, update {update_s:.2f} s, {frames / (collect_s + update_s):,.0f} env-steps/s "
          "(under the profiler)")
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=args.rows))


if __name__ == "__main__":
    main()
