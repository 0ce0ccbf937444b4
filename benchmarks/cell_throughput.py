"""End-to-end env-steps/s of one table cell per method, and the wall time a whole cell would take.

Each cell's run config is composed exactly as ``python -m spacemarl.run +experiment=<table> method=<m>
<overrides>`` composes it (the method configs are the one source of the settings). After one warm-up
iteration (for off-policy learners: their random warm-up episodes, no update), ``--iterations`` training
iterations (collection + updates) are timed; the projected cell time is budget.total_frames / rate plus
nothing else (evaluations and checkpoints are not counted, so a real cell takes somewhat longer).

``--updates K`` (off-policy learners, whose cells are their gradient steps: TransfQMix, CACOM, MAAC, DGN):
instead of whole iterations, one collection and K gradient steps are timed, and the iteration's update
time is the number of gradient steps the learner's schedule runs in it (``updates_due``, counted by
running its real ``update`` with every step after the K-th replaced by the last result) times the mean
step time. A cell of hours is then projected in seconds. On-policy learners are timed by whole
iterations either way; the ``timed by`` column says which.

Usage: python benchmarks/cell_throughput.py --table table4_2 [--methods gcs maac ...] [--iterations 1]
       [--updates K] [--threads 1] [--overrides env.n_agents=5 budget=quick ...]
"""
from __future__ import annotations

import argparse
import tempfile
import time

import torch
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from spacemarl.algorithms import algorithm_entry
from spacemarl.config import validate
from spacemarl.run import CONF_DIR
from spacemarl.training.experiment import Experiment
from spacemarl.training.offpolicy import OffPolicyAlgorithm
from spacemarl.training.rollout import collect


def table_methods(table: str) -> list[str]:
    """The methods a table's multirun sweeps (its conf/experiment/<table>.yaml)."""
    with open(f"{CONF_DIR}/experiment/{table}.yaml") as f:
        return str(yaml.safe_load(f)["hydra"]["sweeper"]["params"]["method"]).split(",")


def cell_config(table: str, method: str, overrides: list[str], run_dir: str):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="config", overrides=[f"+experiment={table}", f"method={method}", *overrides,
                                                       f"run_dir={run_dir}", "logger.progress_bar=false"])
    return validate(OmegaConf.to_object(cfg))


def time_cell(cfg, iterations: int) -> dict:
    """Warm-up iteration, then ``iterations`` timed ones; env steps/s and the projected cell wall time."""
    exp = Experiment(cfg)
    names = exp.env.metric_names
    exp._iterate(names)  # warm-up (off-policy: random episodes, no update yet)
    t0 = time.perf_counter()
    for _ in range(iterations):
        exp._iterate(names)
    dt = time.perf_counter() - t0
    rate = iterations * exp.frames_per_iter / dt
    return {"rate": rate, "s_per_iter": dt / iterations, "frames_per_iter": exp.frames_per_iter,
            "cell_min": cfg.budget.total_frames / rate / 60}


def timed_update(cfg, updates: int) -> tuple[Experiment, float, list[float]]:
    """Warm-up iteration (random episodes), one collection, then the iteration's update with its first
    ``updates`` gradient steps timed; every later step returns the last result and is timed 0.0.
    -> (the experiment, collection seconds, one time per gradient step the schedule ran)."""
    exp = Experiment(cfg)
    exp._iterate(exp.env.metric_names)
    algo = exp.algorithm
    t0 = time.perf_counter()
    data = collect(exp.env, algo.collection_policy(), exp.episodes_per_iter, algo.stored_keys)
    collect_s = time.perf_counter() - t0
    real_step, timed, last = algo.train_step, [], {}

    def train_step(batch):
        if len(timed) >= updates and last:
            timed.append(0.0)
            return last
        t = time.perf_counter()
        last.update(real_step(batch))
        timed.append(time.perf_counter() - t)
        return last
    algo.train_step = train_step
    algo.update(data)
    return exp, collect_s, timed


def time_cell_by_updates(cfg, updates: int) -> dict:
    """An off-policy cell: warm-up iteration (random episodes), then one collection and ``updates`` timed
    gradient steps; the iteration's step count is the learner's own schedule (module docstring)."""
    exp, collect_s, timed = timed_update(cfg, updates)
    n_steps, real = len(timed), [t for t in timed if t > 0.0]
    if not real:
        raise RuntimeError(f"algorithm={cfg.algorithm.name}: no gradient step ran in the iteration after the "
                           "warm-up; time it by whole iterations (--updates 0)")
    s_per_iter = collect_s + n_steps * sum(real) / len(real)
    rate = exp.frames_per_iter / s_per_iter
    return {"rate": rate, "s_per_iter": s_per_iter, "frames_per_iter": exp.frames_per_iter,
            "cell_min": cfg.budget.total_frames / rate / 60, "steps_per_iter": n_steps,
            "s_per_step": sum(real) / len(real)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--table", required=True, help="e.g. table4_2, table4_3, fig3_3")
    ap.add_argument("--methods", nargs="+", help="default: every method the table sweeps")
    ap.add_argument("--iterations", type=int, default=1, help="timed iterations per method (after one warm-up)")
    ap.add_argument("--updates", type=int, default=0,
                    help="off-policy learners: time this many gradient steps instead of whole iterations")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (a table runs one job per core)")
    ap.add_argument("--overrides", nargs="*", default=[], help="Hydra overrides of the cell, e.g. env.n_agents=5")
    args = ap.parse_args()
    if args.updates < 0 or args.iterations < 1:
        ap.error(f"--updates={args.updates} must be >= 0 and --iterations={args.iterations} >= 1")
    torch.set_num_threads(args.threads)
    methods = args.methods or table_methods(args.table)
    print(f"{args.table} {' '.join(args.overrides)}: {args.threads} thread(s), {args.iterations} timed iteration(s)")
    print(f"{'method':>20} {'frames/iter':>12} {'s/iter':>9} {'env-steps/s':>12} {'cell (min)':>11}  timed by")
    for m in methods:
        with tempfile.TemporaryDirectory() as d:
            cfg = cell_config(args.table, m, args.overrides, d)
            by_updates = args.updates > 0 and issubclass(algorithm_entry(cfg.algorithm.name)[0], OffPolicyAlgorithm)
            r = time_cell_by_updates(cfg, args.updates) if by_updates else time_cell(cfg, args.iterations)
        how = (f"{args.updates} of {r['steps_per_iter']} gradient steps ({r['s_per_step']:.2f} s each)" if by_updates
               else f"{args.iterations} iteration(s)")
        print(f"{m:>20} {r['frames_per_iter']:>12} {r['s_per_iter']:>9.1f} {r['rate']:>12.0f} {r['cell_min']:>11.1f}  "
              f"{how}", flush=True)


if __name__ == "__main__":
    main()
