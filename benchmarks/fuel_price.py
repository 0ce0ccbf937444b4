"""What a fuel price buys: the default experiment trained at several ``env.fuel_per_burn`` (SPEC 6).

Trains the default run (``python -m spacemarl.run``: SpaceMARL, cw rendezvous, 3 agents, 3 fixed
obstacles) once per fuel price, then prints one table of the final evaluation (greedy, 100
episodes by default): fuel_per_burn, success_rate, collisions_per_agent, delta_v_per_agent_mps,
burns_per_agent. The table is also written (atomically) to ``<out-dir>/fuel_price.md``.
Usage: python benchmarks/fuel_price.py [--budget quick|smoke] [--fuel 0 0.05 0.2] [--out-dir DIR]
       [--eval-episodes 100] [--reuse] [hydra overrides ...]
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

from spacemarl.utils.io import atomic_write_text

COLUMNS = ("fuel_per_burn", "success_rate", "collisions_per_agent", "delta_v_per_agent_mps", "burns_per_agent")
DEFAULT_FUEL = (0.0, 0.05, 0.2)
BUDGETS = ("quick", "smoke")


def run_dir(out_dir: Path, fuel: float) -> Path:
    return out_dir / f"fuel_{fuel:g}"


def train(out_dir: Path, fuel: float, budget: str, eval_episodes: int, overrides: list[str]) -> None:
    """One training run of the default experiment at this fuel price (a subprocess, as from the shell)."""
    cmd = [sys.executable, "-m", "spacemarl.run", f"run_dir={run_dir(out_dir, fuel)}", f"budget={budget}",
           f"budget.eval_episodes={eval_episodes}", f"env.fuel_per_burn={fuel}", "logger.progress_bar=false",
           *overrides]
    subprocess.run(cmd, check=True)


def final_eval(out_dir: Path, fuel: float) -> dict:
    """The final evaluation of a finished run (summary.json), with its fuel price."""
    path = run_dir(out_dir, fuel) / "summary.json"
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: the run at fuel_per_burn={fuel:g} did not finish")
    ev = json.loads(path.read_text())["final_eval"]
    return {"fuel_per_burn": fuel, "episodes": ev["episodes"], **{k: ev[k] for k in COLUMNS[1:]}}


def table(rows: list[dict], budget: str) -> str:
    """A markdown table, one row per fuel price."""
    episodes = sorted({r["episodes"] for r in rows})
    lines = [f"Fuel price (env.fuel_per_burn), default experiment, budget={budget}; final evaluation, "
             f"{'/'.join(map(str, episodes))} episodes", "",
             "| " + " | ".join(COLUMNS) + " |", "|" + "---:|" * len(COLUMNS)]
    for r in rows:
        lines.append(f"| {r['fuel_per_burn']:g} | {r['success_rate']:.3f} | {r['collisions_per_agent']:.3f} | "
                     f"{r['delta_v_per_agent_mps']:.2f} | {r['burns_per_agent']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--budget", default="quick", choices=BUDGETS, help="quick (default) or smoke (a quick check)")
    ap.add_argument("--fuel", type=float, nargs="+", default=list(DEFAULT_FUEL), help="fuel prices to train at")
    ap.add_argument("--eval-episodes", type=int, default=100, help="episodes of each final evaluation")
    ap.add_argument("--out-dir", default="", help="default: outputs/benchmark_fuel_price/<budget>")
    ap.add_argument("--reuse", action="store_true", help="only tabulate existing runs in --out-dir")
    args, overrides = ap.parse_known_args(argv)
    bad = [f for f in args.fuel if not (math.isfinite(f) and f >= 0)]
    if bad:
        ap.error(f"--fuel {bad[0]!r} is out of range; valid: finite values >= 0")
    if args.eval_episodes < 1:
        ap.error(f"--eval-episodes {args.eval_episodes} is out of range; valid: >= 1")
    out_dir = Path(args.out_dir or f"outputs/benchmark_fuel_price/{args.budget}")
    t0 = time.time()
    if not args.reuse:
        for fuel in args.fuel:
            train(out_dir, fuel, args.budget, args.eval_episodes, overrides)
    text = table([final_eval(out_dir, f) for f in args.fuel], args.budget)
    path = atomic_write_text(out_dir / "fuel_price.md", text)
    print(text + f"\n({len(args.fuel)} runs, {(time.time() - t0) / 60:.1f} min; table written to {path})")
    return text


if __name__ == "__main__":
    main()
