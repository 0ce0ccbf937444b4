"""Evaluation on a fixed set of seeds, greedy actions, SPEC 6 metrics (one definition for all)."""
from __future__ import annotations


import torch

from spacemarl.envs import METRIC_NAMES, EnvConfig, SatelliteEnv
from spacemarl.training.policy import Policy

MAX_EVAL_WORLDS = 100


@torch.no_grad()
def evaluate(policy: Policy, env_cfg: EnvConfig, episodes: int, seed: int, device: str = "cpu",
             greedy: bool = True) -> dict[str, float]:
    """Run ``episodes`` full episodes (in parallel worlds) and return mean and std of every metric.

    The env has its own generator seeded with ``seed`` and the policy acts greedily, so the
    training random stream is not touched and every call sees the same evaluation scenarios.
    """
    worlds = min(episodes, MAX_EVAL_WORLDS)
    env = SatelliteEnv(env_cfg, num_envs=worlds, seed=seed, device=device)
    rows: list[torch.Tensor] = []
    td = env.reset()
    state = policy.initial_state(worlds, env.n_agents)
    while sum(r.shape[0] for r in rows) < episodes:
        for _ in range(env.steps_per_episode):
            action, state = policy.act(td, state, greedy)
            td.set(("agents", "action"), action)
            out = env.step(td)
            td = out["next"]
        rows.append(td["episode_metrics"].double())
        td = env.reset()
        state = policy.initial_state(worlds, env.n_agents)
    table = torch.cat(rows)[:episodes]
    out = {name: float(table[:, k].mean()) for k, name in enumerate(METRIC_NAMES)}
    out.update({f"{name}_std": float(table[:, k].std(unbiased=False)) for k, name in enumerate(METRIC_NAMES)})
    out["episodes"] = int(table.shape[0])
    return out


def format_table(summary: dict[str, float], title: str = "evaluation") -> str:
    """Plain-text table of the SPEC 6 metrics."""
    lines = [f"{title} ({summary.get('episodes', '?')} episodes)", f"{'metric':<28}{'mean':>12}{'std':>12}"]
    for name in METRIC_NAMES:
        if name in summary:
            lines.append(f"{name:<28}{summary[name]:>12.4f}{summary.get(name + '_std', float('nan')):>12.4f}")
    return "\n".join(lines)
