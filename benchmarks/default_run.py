"""The acceptance benchmark of the learner: run the default experiment and report.

Runs ``python -m spacemarl.run`` (SpaceMARL, cw, rendezvous, 3 agents, 3 fixed obstacles,
budget=quick unless overridden), then prints the final evaluation (100 episodes), the wall time,
the peak memory, and writes ``learning_curve.png`` into the run directory.
Usage: python benchmarks/default_run.py [--run-dir DIR] [--reuse] [hydra overrides ...]
"""
from __future__ import annotations

import argparse
import csv
import json
import resource
import subprocess
import sys
import time
from pathlib import Path


def plot(run_dir: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    with open(run_dir / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    fr = [float(r["frames"]) for r in rows]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, key, label in ((axes[0], "success_rate", "success rate"), (axes[1], "collisions_per_agent",
                                                                        "collisions per agent")):
        ax.plot(fr, [float(r[f"train/{key}"]) for r in rows], lw=1, alpha=0.6, label="training episodes (sampled)")
        ev = [(float(r["frames"]), float(r[f"eval/{key}"])) for r in rows if r.get(f"eval/{key}")]
        if ev:
            ax.plot(*zip(*ev), "o-", label="evaluation (greedy, 100 episodes)")
        ax.set_xlabel("env steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend()
    wall = float(rows[-1]["time_s"])
    fig.suptitle(f"SpaceMARL, cw rendezvous, N=3, M=3 ({wall / 60:.1f} min training)")
    out = run_dir / "learning_curve.png"
    fig.savefig(out, dpi=110, bbox_inches="tight")
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--run-dir", default="outputs/benchmark_default")
    ap.add_argument("--reuse", action="store_true", help="only report on an existing run directory")
    args, overrides = ap.parse_known_args()
    run_dir = Path(args.run_dir)
    t0 = time.time()
    if not args.reuse:
        cmd = [sys.executable, "-m", "spacemarl.run", f"run_dir={run_dir}", "logger.progress_bar=false", *overrides]
        subprocess.run(cmd, check=True)
    wall = time.time() - t0
    summary = json.loads((run_dir / "summary.json").read_text())
    ev = summary["final_eval"]
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"success_rate {ev['success_rate']:.3f}  collisions_per_agent {ev['collisions_per_agent']:.3f}  "
          f"episode_fraction {ev['episode_fraction']:.3f}  ({ev['episodes']} episodes)")
    print(f"frames {summary['frames']}  run wall time {summary['wall_time_s'] / 60:.1f} min"
          + (f"  (process {wall / 60:.1f} min, peak RSS {peak:.0f} MB)" if not args.reuse else ""))
    print(f"target: success_rate >= 0.95 and collisions_per_agent <= 0.3 within 15 min -> "
          f"{'MET' if ev['success_rate'] >= 0.95 and ev['collisions_per_agent'] <= 0.3 and summary['wall_time_s'] <= 900 else 'NOT MET'}")
    print(f"learning curve: {plot(run_dir)}")


if __name__ == "__main__":
    main()
