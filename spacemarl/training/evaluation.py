"""Evaluation on a fixed set of seeds, greedy actions, the env's metrics (one definition for all)."""
from __future__ import annotations

from typing import Any

import torch

from spacemarl.envs import build_env
from spacemarl.training.policy import Policy

MAX_EVAL_WORLDS = 100


@torch.no_grad()
def run_episodes(policy: Policy, env, greedy: bool = True, on_step=None) -> torch.Tensor:
    """One episode in every world of ``env`` (reset first); returns its episode_metrics [B, M].

    ``on_step(td_next)`` is called after every step (e.g. to record extra statistics).
    """
    td = env.reset()
    state = policy.initial_state(td)
    while True:
        act, state = policy.act(td, state, greedy)
        for g in env.group_map:
            td.set((g, "action"), act.get((g, "action")))
        td = env.step(td).get("next")
        if on_step is not None:
            on_step(td)
        done = td.get("done").squeeze(-1)
        if bool(done.all()):
            return td.get("episode_metrics").double()
        if bool(done.any()):
            raise RuntimeError("evaluation needs every world's episode to end at the same step")


@torch.no_grad()
def evaluate(policy: Policy, env_cfg: Any, episodes: int, seed: int, device: str = "cpu",
             greedy: bool = True) -> dict[str, float]:
    """Run ``episodes`` full episodes (in parallel worlds) and return mean and std of every metric.

    The env has its own generator seeded with ``seed`` and the policy acts greedily, so the
    training random stream is not touched and every call sees the same evaluation scenarios.
    """
    worlds = min(episodes, MAX_EVAL_WORLDS)
    env = build_env(env_cfg, num_envs=worlds, seed=seed, device=device)
    rows: list[torch.Tensor] = []
    while sum(r.shape[0] for r in rows) < episodes:
        rows.append(run_episodes(policy, env, greedy))
    table = torch.cat(rows)[:episodes].cpu()
    names = env.metric_names
    out = {name: float(table[:, k].mean()) for k, name in enumerate(names)}
    out.update({f"{name}_std": float(table[:, k].std(unbiased=False)) for k, name in enumerate(names)})
    out["episodes"] = int(table.shape[0])
    return out


def format_table(summary: dict[str, float], names: tuple[str, ...] | None = None, title: str = "evaluation") -> str:
    """Plain-text table of the metrics in ``summary`` (those of ``names`` if given, in that order)."""
    if names is None:
        names = tuple(k for k in summary if not k.endswith("_std") and k != "episodes")
    lines = [f"{title} ({summary.get('episodes', '?')} episodes)", f"{'metric':<28}{'mean':>12}{'std':>12}"]
    for name in names:
        if name in summary:
            lines.append(f"{name:<28}{summary[name]:>12.4f}{summary.get(name + '_std', float('nan')):>12.4f}")
    return "\n".join(lines)
