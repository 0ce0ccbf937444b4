"""The random baseline: uniform actions, no learning (evaluated only)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from spacemarl.algorithms import register_algorithm
from spacemarl.algorithms.base import Algorithm, AlgorithmConfig
from spacemarl.training.policy import RandomPolicy, n_actions_of


@dataclass
class RandomConfig(AlgorithmConfig):
    """No hyperparameters: actions are uniform over each group's action set, seeded by ``seed``."""

    name: str = "random"


@register_algorithm("random", RandomConfig)
class Random(Algorithm):
    trains = False

    def __init__(self, cfg: Any, env: Any, device: torch.device):
        super().__init__(cfg, env, device)
        self.n_actions = {g: n_actions_of(env, g) for g in getattr(env, "group_map", {"agents": None})}

    def eval_policy(self) -> RandomPolicy:
        return RandomPolicy(self.n_actions, seed=self.cfg.seed)

    collection_policy = eval_policy

    @classmethod
    def policy_from_state(cls, state: dict[str, Any], env: Any) -> RandomPolicy:
        groups = getattr(env, "group_map", {"agents": None})
        return RandomPolicy({g: n_actions_of(env, g) for g in groups}, seed=state.get("seed", 0))
