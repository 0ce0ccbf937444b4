"""Side by side with an earlier commit, in one run: env throughput, training throughput, the default run.

Checks the base commit out into a git worktree (once, under --worktree-root) and runs each of
the chosen benchmark scripts there and here, alternating, with the same interpreter, so both
see the same host load. Each benchmark's output is printed under its label; the default run
prints its final evaluation.
Usage: python benchmarks/compare_commits.py --base f88b6a1 [--what env train default] [--quick]
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
WHAT = {"env": ["benchmarks/env_throughput.py"], "train": ["benchmarks/train_throughput.py"],
        "default": ["benchmarks/default_run.py"]}


def worktree(base: str, root: Path) -> Path:
    """A checkout of ``base`` (made once with ``git worktree add``)."""
    sha = subprocess.run(["git", "rev-parse", "--short", base], cwd=HERE, check=True, capture_output=True,
                         text=True).stdout.strip()
    path = root / f"spacemarl_{sha}"
    if not path.exists():
        subprocess.run(["git", "worktree", "add", "--detach", "-f", str(path), sha], cwd=HERE, check=True)
    return path


def run(label: str, tree: Path, script: list[str], extra: list[str]) -> None:
    env = dict(os.environ, PYTHONPATH=str(tree))
    print(f"\n===== {label} ({tree}): {' '.join(script + extra)}", flush=True)
    subprocess.run([sys.executable, *script, *extra], cwd=tree, env=env, check=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", required=True, help="the commit to compare with (e.g. the one before a change)")
    ap.add_argument("--what", nargs="+", default=list(WHAT), choices=list(WHAT))
    ap.add_argument("--quick", action="store_true", help="env benchmark: fewer steps")
    ap.add_argument("--worktree-root", default="/tmp")
    args = ap.parse_args()
    base = worktree(args.base, Path(args.worktree_root))
    for what in args.what:
        for label, tree in (("base " + args.base, base), ("this checkout", HERE)):
            extra = ["--quick"] if what == "env" and args.quick else []
            if what == "default":
                extra = [f"--run-dir={tree / 'outputs' / 'benchmark_default'}"]
            run(label, tree, WHAT[what], extra)


if __name__ == "__main__":
    main()
