"""The algorithm interface: what a learner provides to the experiment loop.

The loop (:mod:`spacemarl.training.experiment`) owns the env, collection, evaluation,
checkpoints, logging and resume; an algorithm owns its networks, optimisers and update rule.
Data between them is a TensorDict of whole episodes [B, T] with one sub-tensordict per agent
group (the env's ``group_map``), see :func:`spacemarl.training.rollout.collect`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict

from spacemarl.training.policy import Policy


@dataclass
class AlgorithmConfig:
    """Base of every algorithm's config; ``name`` is the registered name (a preset may share a class)."""

    name: str = ""


class Algorithm:
    """Subclasses implement the methods below; ``trains = False`` for learners without updates.

    ``remote_collection``: whether ``collector.backend=process|ray`` can collect for it. Those workers
    act with the policy of the first :meth:`collection_policy` call, kept in sync by copying the
    parameters of its ``actors``; a learner whose exploring policy changes otherwise (a schedule, a
    warm-up policy) sets it to False, and such a backend is then an error."""

    trains: bool = True
    remote_collection: bool = True
    episodes_per_iteration: int = 1  # whole episodes per world per iteration (the MAPPO family: a config field)

    def __init__(self, cfg: Any, env: Any, device: torch.device):
        """``cfg``: the whole RunConfig (``cfg.algorithm`` is this algorithm's config); ``env`` the training env."""
        self.cfg, self.device = cfg, device

    @classmethod
    def validate(cls, cfg: Any) -> None:
        """Cross-field checks of ``cfg`` that concern this algorithm (raise ConfigError)."""

    def collection_policy(self) -> Policy:
        """The exploring policy that collects training data (records what :meth:`update` needs)."""
        raise NotImplementedError

    def eval_policy(self) -> Policy:
        """The policy that is evaluated (greedy)."""
        raise NotImplementedError

    def update(self, data: TensorDict) -> dict[str, float]:
        """Learn from one iteration's episodes; returns scalar statistics to log."""
        raise NotImplementedError

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly (networks, optimisers, normalisers, own generators)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Inverse of :meth:`state_dict`."""

    def init_from(self, state: dict[str, Any], source: str) -> None:
        """Start from another run's learned state (transfer): weights and normalisers, not optimisers."""
        raise NotImplementedError(f"{type(self).__name__} cannot start from a checkpoint")

    @classmethod
    def policy_from_state(cls, state: dict[str, Any], env: Any) -> Policy:
        """The greedy policy of a saved state (``python -m spacemarl.evaluate``, ``eval_n_agents``), for an
        env that may differ in team size."""
        raise NotImplementedError(f"{cls.__name__} has no saved policy")
