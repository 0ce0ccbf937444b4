"""Shared builders for the model tests."""
from __future__ import annotations

import torch
from torchrl.envs.utils import step_mdp

from spacemarl.envs import make_env
from spacemarl.models import GraphEncoder

GRAPH_KEYS = ("node_features", "node_type", "edge_mask", "edge_dist")


def graph_env(n_agents: int = 3, n_obstacles: int = 3, num_envs: int = 8, radius_km: float = 0.9, seed: int = 0):
    return make_env("cw", "rendezvous", n_agents=n_agents, n_obstacles=n_obstacles, num_envs=num_envs,
                    info_mode="graph", sensing_radius_km=radius_km, seed=seed)


def rollout(env, steps: int, seed: int = 0):
    """Reset, then ``steps`` random steps; returns the stacked observations, batch [B, steps + 1]."""
    torch.manual_seed(seed)
    keys = [("agents", k) for k in ("observation",) + GRAPH_KEYS]
    td = env.reset()
    obs = [td.select(*keys).clone()]
    for _ in range(steps):
        td = step_mdp(env.rand_step(td))
        obs.append(td.select(*keys).clone())
    return torch.stack(obs, 1)


def graph_args(agents):
    return tuple(agents[k] for k in GRAPH_KEYS)


def encoder_pair(seed: int = 0, **kw) -> tuple[GraphEncoder, GraphEncoder]:
    """(dense, pyg) encoders with the same weights."""
    torch.manual_seed(seed)
    dense = GraphEncoder(backend="dense", **kw)
    ref = GraphEncoder(backend="pyg", **kw)
    ref.load_state_dict(dense.state_dict())
    return dense, ref
