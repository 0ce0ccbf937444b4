"""Foster-Pc throughput (conjunctions/s) and the n = 30 repeated-game time.

Run: python benchmarks/pc_throughput.py [--threads N]
Batches are Alfano (2009) cases perturbed at random (realistic geometry), so both
quadrature branches of spacemarl.game.pc are exercised.
"""

from __future__ import annotations

import argparse
import json
import time
from importlib import resources

import numba
import numpy as np

from spacemarl.game.pc import pc_foster


def alfano_batch(n: int, seed: int = 0) -> tuple[np.ndarray, ...]:
    cases = [c for c in json.loads(resources.files("spacemarl.data")
                                   .joinpath("pc_alfano2009.json").read_text())
             if c["expected_pc"] is not None]
    rng = np.random.default_rng(seed)
    k = rng.integers(0, len(cases), n)
    get = lambda key: np.array([np.asarray(c[key], float) for c in cases])  # noqa: E731
    r1, v1, r2, v2 = get("r1")[k], get("v1")[k], get("r2")[k], get("v2")[k]
    C1, C2 = get("C1")[k][:, :3, :3], get("C2")[k][:, :3, :3]
    scale = np.exp(rng.normal(0, 0.5, (n, 1, 1)))  # covariance size varies
    r2 = r2 + rng.normal(0, 1.0, (n, 3))  # miss varies by ~1 m
    return r1, v1, C1 * scale, r2, v2, C2 * scale, get("HBR")[k]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--threads", type=int, default=numba.config.NUMBA_NUM_THREADS)
    args = p.parse_args()
    numba.set_num_threads(args.threads)
    pc_foster(*alfano_batch(10))  # JIT warm-up (cached after the first run)
    print(f"Foster Pc, numba threads = {numba.get_num_threads()}")
    for n in (1_000, 100_000, 1_000_000):
        batch = alfano_batch(n)
        best = np.inf
        for _ in range(3 if n < 1_000_000 else 2):
            t0 = time.perf_counter()
            pc_foster(*batch)
            best = min(best, time.perf_counter() - t0)
        print(f"  batch {n:>9,d}: {n / best:14,.0f} conjunctions/s  ({best * 1e3:8.2f} ms)")
    print(f"  600,000 CDMs/day at the 1e6 rate: {600_000 / (n / best):.2f} s")

    from spacemarl.game.conjunction import ConjunctionScenario, pc_table
    from spacemarl.game.repeated import describe, solve_exact

    t0 = time.perf_counter()
    sc = ConjunctionScenario()
    sc.initial_states()  # the two true orbits (scenario set-up)
    t1 = time.perf_counter()
    tab = pc_table(sc, 30, 720.0)
    t2 = time.perf_counter()
    sol = solve_exact(tab["pc"])
    t3 = time.perf_counter()
    print(f"Repeated game n = 30: {t3 - t0:.2f} s total = orbit set-up {t1 - t0:.2f} s + "
          f"EKF tracking, covariance propagation and Pc {t2 - t1:.2f} s + backward "
          f"induction {t3 - t2:.3f} s -> {describe(sol)}")


if __name__ == "__main__":
    main()
