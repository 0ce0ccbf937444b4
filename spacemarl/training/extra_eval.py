"""Evaluations beyond the SPEC 6 means, for the thesis chapter 3 tables.

* :func:`evaluate_detailed`: the same episodes as :func:`spacemarl.training.evaluation.evaluate`
  (same env seed, greedy actions), plus one row per episode and per agent (reached, distance
  travelled, control actions, collisions, reward, start-goal and final goal distances,
  agent-agent connectivity) and their means per agent and per class (clean vs noisy satellites,
  Table 3.7, Table A.3).
* :func:`policy_for_team`: a trained algorithm's greedy policy for another team size (Table 3.2).
"""
from __future__ import annotations

from dataclasses import replace

import torch

from spacemarl.envs import METRIC_NAMES, EnvConfig, build_env
from spacemarl.envs import metrics as M
from spacemarl.training.evaluation import MAX_EVAL_WORLDS
from spacemarl.training.policy import Policy

AGENT_FIELDS = ("reached", "actions", "distance_m", "collision_steps", "collision_events", "reward",
                "start_goal_distance_m", "final_goal_distance_m")


def policy_for_team(algorithm, env_cfg: EnvConfig, device: str = "cpu") -> Policy:
    """``algorithm``'s greedy policy for the team of ``env_cfg`` (rebuilt from its learned state)."""
    probe = build_env(env_cfg, num_envs=1, seed=0, device=device)
    return type(algorithm).policy_from_state({**algorithm.state_dict(), "seed": algorithm.cfg.seed}, probe)


def team_config(env_cfg: EnvConfig, n_agents: int) -> EnvConfig:
    """``env_cfg`` with ``n_agents`` satellites (per-agent noise truncated or padded with 0)."""
    return replace(env_cfg, n_agents=n_agents, noise_sigma=list(env_cfg.noise_sigma)[:n_agents])


@torch.no_grad()
def evaluate_detailed(policy: Policy, env_cfg: EnvConfig, episodes: int, seed: int, device: str = "cpu",
                      greedy: bool = True) -> tuple[dict, dict]:
    """(summary, rows). ``rows``: {"metrics": {name: [episodes]}, "agents": {field: [episodes][N]},
    "connectivity": [episodes][N][N] (share of steps with an edge between agents i and j)}.
    ``summary``: {"per_agent": [{field: mean}], "per_class": {"clean": {...}, "noisy": {...}},
    "connectivity_pairs": {"clean-clean", "clean-noisy", "noisy-noisy"}, "noise_sigma": [...]}.
    """
    worlds = min(episodes, MAX_EVAL_WORLDS)
    env = build_env(env_cfg, num_envs=worlds, seed=seed, device=device)
    n, steps, L_m = env.n_agents, env.steps_per_episode, env.units.length_km * 1e3
    metric_rows, agent_rows, conn_rows = [], [], []
    done = 0
    td = env.reset()
    while done < episodes:
        state = policy.initial_state(td)
        start = env.state[:, :n, :2].clone()
        start_goal = (env.goal_pos - start).norm(dim=-1) * L_m
        conn = torch.zeros(worlds, n, n, dtype=torch.float64)
        for _ in range(steps):
            act, state = policy.act(td, state, greedy)
            td.set(("agents", "action"), act.get(("agents", "action")))
            td = env.step(td)["next"]
            pos = env.state[:, :n, :2]
            d = (pos.unsqueeze(1) - pos.unsqueeze(2)).norm(dim=-1)  # [B, N, N]
            conn += ((d > 0) & (d < env.rho)).double()
        acc = env.acc.double()
        final_goal = (env.goal_pos - env.state[:, :n, :2]).norm(dim=-1).double() * L_m
        per_agent = torch.stack([
            (acc[..., M.REACHED] > 0).double(), acc[..., M.BURNS], acc[..., M.DISTANCE] * L_m,
            acc[..., M.COLL_STEPS], acc[..., M.COLL_EVENTS], acc[..., M.REWARD], start_goal.double(), final_goal,
        ], -1)  # [B, N, F]
        metric_rows.append(td["episode_metrics"].double())
        agent_rows.append(per_agent)
        conn_rows.append(conn / steps)
        done += worlds
        td = env.reset()
    met = torch.cat(metric_rows)[:episodes]
    ag = torch.cat(agent_rows)[:episodes]
    conn = torch.cat(conn_rows)[:episodes]
    rows = {"metrics": {k: met[:, i].tolist() for i, k in enumerate(METRIC_NAMES)},
            "agents": {k: ag[..., i].tolist() for i, k in enumerate(AGENT_FIELDS)},
            "connectivity": conn.tolist()}
    sigma = env_cfg.noise_per_agent()[:n]
    noisy = torch.tensor([s > 0 for s in sigma])
    means = ag.mean(0)  # [N, F]
    summary: dict = {"noise_sigma": sigma, "episodes": int(ag.shape[0]),
                     "per_agent": [{k: float(means[a, i]) for i, k in enumerate(AGENT_FIELDS)} for a in range(n)]}
    per_class = {}
    for name, mask in (("clean", ~noisy), ("noisy", noisy)):
        if bool(mask.any()):
            per_class[name] = {k: float(ag[:, mask, i].mean()) for i, k in enumerate(AGENT_FIELDS)}
            per_class[name]["count"] = int(mask.sum())
    summary["per_class"] = per_class
    pairs = {}
    off = ~torch.eye(n, dtype=torch.bool)
    for name, a_mask, b_mask in (("clean-clean", ~noisy, ~noisy), ("clean-noisy", ~noisy, noisy),
                                 ("noisy-noisy", noisy, noisy)):
        sel = a_mask.view(-1, 1) & b_mask.view(1, -1) & off
        if bool(sel.any()):
            pairs[name] = float(conn[:, sel].mean())
    summary["connectivity_pairs"] = pairs
    return summary, rows
