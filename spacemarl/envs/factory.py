"""make_env: the public constructor."""
from __future__ import annotations

import torch

from spacemarl.envs.config import EnvConfig
from spacemarl.envs.satellite_env import SatelliteEnv


def make_env(dynamics: str = "cw", task: str = "rendezvous", n_agents: int = 3, n_obstacles: int = 3,
             num_envs: int = 64, info_mode: str = "graph", seed: int | None = 0,
             dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu",
             **overrides) -> SatelliteEnv:
    """Build a batched environment; ``overrides`` are any other :class:`EnvConfig` fields."""
    cfg = EnvConfig.from_kwargs(dynamics=dynamics, task=task, n_agents=n_agents, n_obstacles=n_obstacles,
                                info_mode=info_mode, **overrides)
    return SatelliteEnv(cfg, num_envs=num_envs, seed=seed, dtype=dtype, device=device)


def env_from_config(cfg: EnvConfig, num_envs: int, seed: int | None = 0, dtype: torch.dtype = torch.float32,
                    device: str | torch.device = "cpu", **changes) -> SatelliteEnv:
    """Build ``num_envs`` worlds from an EnvConfig (e.g. the Hydra one), optionally changing some fields."""
    from dataclasses import replace
    return SatelliteEnv(replace(cfg, **changes).validate(), num_envs=num_envs, seed=seed, dtype=dtype, device=device)
