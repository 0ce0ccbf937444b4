"""The time of each of an off-policy cell's first gradient steps, one by one.

``cell_throughput.py --updates K`` averages K steps, so a step that does more than the others (CACOM's
first step also trains its gate, which then trains once every ``train_gate_interval`` frames) weighs
1/K there. This prints every step, and the mean of the steps after the first. The cell's config is
composed as ``python -m spacemarl.run +experiment=<table> method=<m> <overrides>`` composes it; after
the warm-up iteration (random episodes) one iteration's episodes are collected and its update runs,
timing its first ``--steps`` gradient steps (the rest return the last result).

Usage: python benchmarks/step_times.py --table table4_2 --method cacom [--steps 4] [--threads 1]
       [--overrides env.n_agents=10 budget=quick]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from cell_throughput import cell_config, timed_update  # noqa: E402

from spacemarl.algorithms import algorithm_entry  # noqa: E402
from spacemarl.training.offpolicy import OffPolicyAlgorithm  # noqa: E402


def step_times(cfg, steps: int) -> list[float]:
    """The times of the first ``steps`` gradient steps of one iteration's update (``timed_update``)."""
    return [t for t in timed_update(cfg, steps)[2] if t > 0.0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--table", required=True, help="e.g. table4_2, table4_3")
    ap.add_argument("--method", required=True, help="an off-policy method of the table, e.g. cacom, transfqmix")
    ap.add_argument("--steps", type=int, default=4, help="gradient steps to time (>= 2)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--overrides", nargs="*", default=[], help="Hydra overrides of the cell, e.g. env.n_agents=10")
    args = ap.parse_args()
    if args.steps < 2:
        ap.error(f"--steps={args.steps} must be >= 2 (the first step is reported apart from the rest)")
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as d:
        cfg = cell_config(args.table, args.method, args.overrides, d)
        if not issubclass(algorithm_entry(cfg.algorithm.name)[0], OffPolicyAlgorithm):
            ap.error(f"--method={args.method} is on-policy (algorithm={cfg.algorithm.name}); time it with "
                     "cell_throughput.py")
        times = step_times(cfg, args.steps)
    if len(times) < 2:
        raise SystemExit(f"only {len(times)} gradient step ran in the iteration; nothing to compare")
    rest = times[1:]
    print(f"{args.table} {args.method} {' '.join(args.overrides)}, {args.threads} thread(s): step times (s) "
          + " ".join(f"{t:.2f}" for t in times)
          + f" | first {times[0]:.2f}, mean of the rest {sum(rest) / len(rest):.2f}")


if __name__ == "__main__":
    main()
