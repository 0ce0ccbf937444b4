"""Env throughput through EnvBase.step_and_maybe_reset (issue 2 benchmark).

Prints env-steps/s and agent-steps/s for B in {64, 1024, 4096}, N in {3, 10}, M = 3,
info_mode=graph, torch threads 1 and 2, and a raw-torch CW kernel (state @ Phi^T + burn) beside it.
Then the async env (SPEC 7) beside the synchronous one at B=4096, N=3 (issue 12's >= 50 % floor), and
Rover-Tower (4 pairs; sync, async, async with one group and the pair graph) beside the satellite env.
Usage: python benchmarks/env_throughput.py [--quick] [--backend auto|numba|torch] [--async-only|--rover-tower-only]
"""
from __future__ import annotations

import argparse
import time

import torch

from spacemarl.envs import make_env
from spacemarl.envs.config import BACKENDS
from spacemarl.utils.allocator import tune_allocator


# Issue 2's floors on the 2-core development CPU, env-steps/s per (B, N)
FLOORS = {(4096, 3): 2.0e6, (4096, 10): 0.5e6, (64, 3): 2.5e5}


def floor_check(b: int, n: int, rate: float) -> str:
    floor = FLOORS.get((b, n))
    if floor is None:
        return ""
    return f"{'met' if rate >= floor else 'BELOW'} (floor {floor:.3g})"


def time_env(b: int, n: int, steps: int, backend: str, info_mode: str = "graph") -> float:
    env = make_env("cw", "rendezvous", n_agents=n, n_obstacles=3, num_envs=b, info_mode=info_mode, seed=0,
                   backend=backend)
    return steps_per_second(env, b, steps)


def steps_per_second(env, b: int, steps: int) -> float:
    """env-steps/s of ``env`` through step_and_maybe_reset under random actions (every agent group's),
    after 20 warm-up steps."""
    gen = torch.Generator().manual_seed(0)
    groups = {g: env.full_action_spec[g, "action"].shape[-1] for g in env.group_map}
    actions = {g: torch.randint(0, 5, (16, b, k), generator=gen) for g, k in groups.items()}
    td = env.reset()
    with torch.no_grad():
        for k in range(20):
            for g in groups:
                td.set((g, "action"), actions[g][k % 16])
            _, td = env.step_and_maybe_reset(td)
        t0 = time.perf_counter()
        for k in range(steps):
            for g in groups:
                td.set((g, "action"), actions[g][k % 16])
            _, td = env.step_and_maybe_reset(td)
        return b * steps / (time.perf_counter() - t0)


def rover_tower_rows(quick: bool) -> None:
    """Issue 13: Rover-Tower (4 pairs) at B=4096 beside the satellite env (N=3, M=3) in the same run."""
    from spacemarl.envs import RoverTowerConfig
    from spacemarl.envs.registry import build_env
    steps = 100 if quick else 400
    print("\nRover-Tower (4 rovers, 4 towers) beside the satellite env, B=4096, alternating, best of 3")
    print(f"{'threads':>7} {'env':<40} {'env-steps/s':>12} {'agent-steps/s':>14}")
    variants = (("satellite cw rendezvous N=3 (sync)", None, 3), ("rover_tower sync", {}, 8),
                ("rover_tower async", {"mode": "async"}, 8),
                ("rover_tower async, one group + graph", {"mode": "async", "groups": "single", "info_mode": "graph"}, 8))
    for threads in (1, 2):
        torch.set_num_threads(threads)
        best = {name: 0.0 for name, _, _ in variants}
        for _ in range(3):
            for name, kw, _ in variants:
                env = make_env(num_envs=4096, seed=0) if kw is None else build_env(RoverTowerConfig(**kw), 4096, seed=0)
                best[name] = max(best[name], steps_per_second(env, 4096, steps))
        for name, _, agents in variants:
            print(f"{threads:>7} {name:<40} {best[name]:>12.3g} {best[name] * agents:>14.3g}", flush=True)


def time_async_env(b: int, n: int, steps: int, backend: str, **settings) -> float:
    """As :func:`time_env`, for the asynchronous env (SPEC 7) wrapping the same satellite env."""
    from spacemarl.envs import AsyncEnvConfig
    from spacemarl.envs.registry import build_env
    env = build_env(AsyncEnvConfig(n_agents=n, n_obstacles=3, info_mode="graph", backend=backend, **settings),
                    num_envs=b, seed=0)
    return steps_per_second(env, b, steps)


def async_rows(backend: str, quick: bool) -> None:
    """Issue 12: the async env keeps >= 50 % of the synchronous env's rate at B=4096, N=3 (same run)."""
    steps = 100 if quick else 400
    print("\nasync env (SPEC 7) beside the synchronous env, B=4096, N=3, M=3, alternating, best of 3")
    print(f"{'threads':>7} {'variant':<34} {'env-steps/s':>12} {'vs sync':>8}")
    variants = (("sync", None), ("async (defaults)", {}),
                ("async max_active=2, accumulate", {"max_active": 2, "between_decisions": "accumulate"}))
    for threads in (1, 2):
        torch.set_num_threads(threads)
        best = {name: 0.0 for name, _ in variants}
        for _ in range(3):
            for name, kw in variants:
                rate = time_env(4096, 3, steps, backend) if kw is None else time_async_env(4096, 3, steps, backend, **kw)
                best[name] = max(best[name], rate)
        for name, _ in variants:
            ratio = best[name] / best["sync"]
            flag = "" if name == "sync" else ("  met (>= 50 %)" if ratio >= 0.5 else "  BELOW 50 %")
            print(f"{threads:>7} {name:<34} {best[name]:>12.3g} {ratio:>7.0%}{flag}", flush=True)


def time_raw_kernel(b: int, n: int, steps: int) -> float:
    env = make_env("cw", "rendezvous", n_agents=n, n_obstacles=3, num_envs=1, info_mode="local")
    phi_t, table = env._phi.T.contiguous(), env._burn_table
    state = torch.zeros(b * n, 4)
    actions = torch.randint(0, 5, (16, b * n))
    t0 = time.perf_counter()
    for k in range(steps):
        state = torch.addmm(table[actions[k % 16]], state, phi_t)
    return b * steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer steps (a rough number)")
    ap.add_argument("--backend", default="auto", choices=BACKENDS, help="env step implementation")
    ap.add_argument("--no-tune-malloc", action="store_true", help="keep glibc's default allocator settings")
    ap.add_argument("--async-only", action="store_true", help="only the async env's rows (issue 12)")
    ap.add_argument("--rover-tower-only", action="store_true", help="only the Rover-Tower rows (issue 13)")
    args = ap.parse_args()
    tuned = False if args.no_tune_malloc else tune_allocator()
    print(f"allocator tuned: {tuned}")
    backend = make_env(num_envs=1, backend=args.backend).backend
    print(f"torch {torch.__version__}, backend {backend}, info_mode=graph, M=3, cw rendezvous")
    if args.async_only:
        async_rows(args.backend, args.quick)
        return
    if args.rover_tower_only:
        rover_tower_rows(args.quick)
        return
    print(f"{'threads':>7} {'B':>5} {'N':>3} {'env-steps/s':>12} {'agent-steps/s':>14} {'raw CW kernel':>14}  floor")
    for threads in (1, 2):
        torch.set_num_threads(threads)
        for n in (3, 10):
            for b in (64, 1024, 4096):
                steps = max(50, int((300 if args.quick else 1500) * 64 / max(b, 64) ** 0.7))
                rate = time_env(b, n, steps, args.backend)
                raw = time_raw_kernel(b, n, steps)
                print(f"{threads:>7} {b:>5} {n:>3} {rate:>12.3g} {rate * n:>14.3g} {raw:>14.3g}  "
                      f"{floor_check(b, n, rate)}", flush=True)
    async_rows(args.backend, args.quick)
    rover_tower_rows(args.quick)


if __name__ == "__main__":
    main()
