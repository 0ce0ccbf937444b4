"""End-to-end training throughput (collection + PPO updates), env steps per second, old vs new path.

For spacemarl (graph) and rmappo (MLP, global observations) at N = 3 and N = 10 (M = 3 obstacles),
builds learners that differ only in their update path (``PATHS``: old, the reference update and
networks; fast, the fast paths with the actor and critic sides one after the other; new, the
default: the fast paths with ``parallel_actor_critic``) and times them side by side in one
process: after one warm-up iteration each, the iterations alternate old, fast, new, old, ... so
all see the same machine load. Prints env steps/s end to end and split into collection and update, and the speed-up.
``--rss`` also runs each path alone in a fresh process and prints its peak resident memory.
On a host shared with other jobs, OpenMP's spin-waiting makes multi-threaded timings erratic
(measured: 10x slower and varying); ``OMP_WAIT_POLICY=PASSIVE`` or ``--threads 1`` keep them stable.
``--collectors direct process`` adds a table of the new path collected by each ``collector.backend``
(``process`` / ``ray`` with ``--workers`` TorchRL worker envs of num_envs / workers worlds each).
The off-policy learners (vdn, qmix, rmaddpg, matd3, dgn: their method configs' networks and info
modes, Table A.2 settings) have one path; an iteration is one episode per world plus one gradient
step per collected episode (A.2's train interval), so their rows are comparable to MAPPO's per env step.

Usage: python benchmarks/train_throughput.py [--iterations 3] [--epochs 10] [--num-envs 128]
       [--agents 3 10] [--algorithms spacemarl rmappo vdn qmix rmaddpg matd3 dgn] [--path old fast new]
       [--threads 0] [--rss]
       [--collectors direct process ray] [--workers 2]
"""
from __future__ import annotations

import argparse
from dataclasses import replace
import multiprocessing as mp
import os
import resource
import tempfile
import time

import torch

from spacemarl.algorithms.mappo import MAPPOConfig
from spacemarl.config import BudgetConfig, CollectorConfig, LoggerConfig, ModelConfig, RunConfig, validate
from spacemarl.envs import EnvConfig
from spacemarl.training.experiment import Experiment
from spacemarl.training.rollout import collect
from spacemarl.utils.allocator import tune_allocator

# Each path's MAPPO settings: old = the reference update; fast = the fast paths with the actor and
# critic one after the other (the previous default); new = today's default (parallel_actor_critic auto).
PATHS = {"old": {"fast_update": False, "parallel_actor_critic": False},
         "fast": {"fast_update": True, "parallel_actor_critic": False},
         "new": {"fast_update": True, "parallel_actor_critic": None}}
PPO = ("spacemarl", "rmappo")
# Off-policy learners: (model settings, info_mode) of their conf/method/<name>.yaml.
OFF_POLICY = {"vdn": ({}, "global"), "qmix": ({}, "global"), "rmaddpg": ({}, "global"), "matd3": ({}, "global"),
              "dgn": ({"hidden": 128, "recurrent": False}, "graph")}
# The asynchronous env (SPEC 7, 125-step episodes, no obstacles): AsyncCoMARL (conf/method/asynccomarl.yaml)
# and the synchronous SpaceMARL learner beside it on the same env (Table 4.1).
ASYNC = {"asynccomarl": ("asynccomarl", {"actor_sharing": "individual", "critic_own_observation": True}),
         "spacemarl_async": ("spacemarl", {})}


def algorithm_preset(name: str) -> dict:
    """The settings conf/algorithm/<name>.yaml gives its algorithm (e.g. asynccomarl's episodes per iteration)."""
    from omegaconf import OmegaConf

    from spacemarl.run import CONF_DIR
    node = OmegaConf.to_container(OmegaConf.load(os.path.join(CONF_DIR, "algorithm", f"{name}.yaml")))
    return {k: v for k, v in node.items() if k not in ("defaults", "name")}


def experiment(algorithm: str, n_agents: int, epochs: int, num_envs: int, path: str = "new", seed: int = 0,
               collector: str = "direct", workers: int = 1) -> Experiment:
    """The benchmark's training setup (SPEC 5 hyperparameters, budget defaults) on one of ``PATHS``."""
    env = EnvConfig(n_agents=n_agents, n_obstacles=3)
    if algorithm in ASYNC:
        from spacemarl.envs import AsyncEnvConfig
        name, extra = ASYNC[algorithm]
        algo = MAPPOConfig(name=name, ppo_epochs=epochs, **PATHS[path], **algorithm_preset(name))
        model = ModelConfig(name="graph", **extra)
        env, info = AsyncEnvConfig(n_agents=n_agents), "graph"
    elif algorithm in OFF_POLICY:
        from spacemarl.algorithms import algorithm_entry
        extra, info = OFF_POLICY[algorithm]
        algo, model = algorithm_entry(algorithm)[1](name=algorithm), ModelConfig(name="mlp", **extra)
    else:
        name, info = ("graph", "graph") if algorithm == "spacemarl" else ("mlp", "global")
        algo, model = MAPPOConfig(name=algorithm, ppo_epochs=epochs, **PATHS[path]), ModelConfig(name=name)
    cfg = validate(RunConfig(env=replace(env, info_mode=info), algorithm=algo,
                             model=model, budget=BudgetConfig(num_envs=num_envs), seed=seed,
                             logger=LoggerConfig(backends=[], progress_bar=False), run_dir=tempfile.mkdtemp(),
                             collector=CollectorConfig(backend=collector, workers=workers)))
    ex = Experiment(cfg)
    if collector != "direct":
        from spacemarl.training.collector import make_collector
        ex.collector = make_collector(cfg, ex.env, ex.algorithm.collection_policy(), ex.episodes_per_iter,
                                      ex.algorithm.stored_keys)
    return ex


def iteration(ex: Experiment) -> tuple[float, float]:
    """One training iteration (collect, update); returns (collect seconds, update seconds)."""
    algo = ex.algorithm
    t0 = time.perf_counter()
    if ex.collector is not None:
        algo.collection_policy()
        data = ex.collector.collect()
    else:
        data = collect(ex.env, algo.collection_policy(), ex.episodes_per_iter, algo.stored_keys)
    t1 = time.perf_counter()
    algo.update(data)
    return t1 - t0, time.perf_counter() - t1


def measure(algorithm: str, n_agents: int, iterations: int, epochs: int, num_envs: int,
            paths: list[str]) -> dict[str, tuple[float, float, float]]:
    """Per path: (end-to-end, collect, update) env steps/s over ``iterations`` alternating iterations."""
    exs = {p: experiment(algorithm, n_agents, epochs, num_envs, p) for p in paths}
    for ex in exs.values():  # warm-up: kernels compile, allocator settles (off-policy: the random episodes)
        while getattr(ex.algorithm, "episodes", 1) <= getattr(ex.algorithm.a, "warmup_episodes", 0):
            iteration(ex)
        iteration(ex)
    spent = {p: [0.0, 0.0] for p in paths}
    for _ in range(iterations):
        for p, ex in exs.items():
            c, u = iteration(ex)
            spent[p][0] += c
            spent[p][1] += u
    out = {}
    for p, (c, u) in spent.items():
        frames = iterations * exs[p].frames_per_iter
        out[p] = (frames / (c + u), frames / c, frames / u)
    return out


def measure_collectors(algorithm: str, n_agents: int, iterations: int, epochs: int, num_envs: int,
                       collectors: list[str], workers: int) -> dict[str, tuple[float, float, float]]:
    """New path, per collector.backend: (end-to-end, collect, update) env steps/s, iterations alternating."""
    exs = {c: experiment(algorithm, n_agents, epochs, num_envs, collector=c,
                         workers=1 if c == "direct" else workers) for c in collectors}
    try:
        for ex in exs.values():
            iteration(ex)
        spent = {c: [0.0, 0.0] for c in collectors}
        for _ in range(iterations):
            for c, ex in exs.items():
                col, upd = iteration(ex)
                spent[c][0] += col
                spent[c][1] += upd
    finally:
        for ex in exs.values():
            if ex.collector is not None:
                ex.collector.shutdown()
    return {c: (iterations * exs[c].frames_per_iter / (col + upd), iterations * exs[c].frames_per_iter / col,
                iterations * exs[c].frames_per_iter / upd) for c, (col, upd) in spent.items()}


def _own_peak_rss_mb() -> float:
    """This process's peak resident memory: VmHWM (Linux; ru_maxrss would include the forked parent's)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _peak_rss_child(args: tuple, queue) -> None:
    tune_allocator()
    algorithm, n_agents, epochs, num_envs, path, threads = args
    if threads:
        torch.set_num_threads(threads)
    iteration(experiment(algorithm, n_agents, epochs, num_envs, path))
    queue.put(_own_peak_rss_mb())


def peak_rss_mb(algorithm: str, n_agents: int, epochs: int, num_envs: int, path: str, threads: int) -> float:
    """Peak resident memory (MB) of one training iteration on one path, in a fresh process."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_peak_rss_child, args=((algorithm, n_agents, epochs, num_envs, path, threads), queue))
    proc.start()
    rss = queue.get()
    proc.join()
    return rss


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=3, help="timed iterations per path (after one warm-up)")
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--num-envs", type=int, default=128, help="parallel worlds (budget=thesis: 128)")
    ap.add_argument("--agents", type=int, nargs="+", default=[3, 10])
    ap.add_argument("--algorithms", nargs="+", default=list(PPO), choices=list(PPO) + list(ASYNC) + list(OFF_POLICY))
    ap.add_argument("--path", nargs="+", default=["old", "new"], choices=list(PATHS),
                    help="paths timed side by side (speed-up: against the first)")
    ap.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0: torch's default)")
    ap.add_argument("--rss", action="store_true", help="also the peak memory of each path alone")
    ap.add_argument("--collectors", nargs="+", default=[], choices=["direct", "process", "ray"],
                    help="also a table of the new path per collector.backend (e.g. direct process)")
    ap.add_argument("--workers", type=int, default=2, help="collector.workers of the process / ray rows")
    args = ap.parse_args()
    tune_allocator()
    if args.threads:
        torch.set_num_threads(args.threads)
    paths = list(dict.fromkeys(args.path))
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()} (OMP_WAIT_POLICY="
          f"{os.environ.get('OMP_WAIT_POLICY', 'unset')}), worlds {args.num_envs}, PPO epochs {args.epochs}, rollout "
          f"2 episodes/iteration (asynccomarl: 1 of 125 steps), {args.iterations} timed iterations per path (alternating)")
    head = f"{'algorithm':<15}{'N':>3}{'path':>6}{'end-to-end steps/s':>20}{'collect steps/s':>17}{'update steps/s':>16}"
    print(head + ("    speed-up" if len(paths) > 1 else "") + ("   peak RSS MB" if args.rss else ""), flush=True)
    for algorithm in args.algorithms:
        for n in args.agents:
            own = paths if algorithm in PPO or algorithm in ASYNC else ["new"]  # off-policy: one path
            res = measure(algorithm, n, args.iterations, args.epochs, args.num_envs, own)
            for p in own:
                e2e, col, upd = res[p]
                line = f"{algorithm:<15}{n:>3}{p:>6}{e2e:>20.0f}{col:>17.0f}{upd:>16.0f}"
                if len(paths) > 1:
                    line += f"{e2e / res[own[0]][0]:>11.2f}x" if p != own[0] else " " * 12
                if args.rss:
                    line += f"{peak_rss_mb(algorithm, n, args.epochs, args.num_envs, p, args.threads):>14.0f}"
                print(line, flush=True)
    if args.collectors:
        print(f"\nnew path by collector.backend ({args.workers} workers for process / ray)")
        print(f"{'algorithm':<15}{'N':>3}{'collector':>12}{'end-to-end steps/s':>20}{'collect steps/s':>17}"
              f"{'update steps/s':>16}", flush=True)
        for algorithm in args.algorithms:
            for n in args.agents:
                res = measure_collectors(algorithm, n, args.iterations, args.epochs, args.num_envs, args.collectors,
                                         args.workers)
                for c, (e2e, col, upd) in res.items():
                    label = c if c == "direct" else f"{c} x{args.workers}"
                    print(f"{algorithm:<15}{n:>3}{label:>12}{e2e:>20.0f}{col:>17.0f}{upd:>16.0f}", flush=True)


if __name__ == "__main__":
    main()
