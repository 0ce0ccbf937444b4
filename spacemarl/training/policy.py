"""The policy interface used by rollouts and evaluation."""
from __future__ import annotations

from typing import Protocol

import torch
from tensordict import TensorDictBase


class Policy(Protocol):
    """Maps an observation tensordict (batch [B]) and a recurrent state to actions [B, N]."""

    def initial_state(self, batch: int, n_agents: int) -> torch.Tensor | None: ...

    def act(self, td: TensorDictBase, state: torch.Tensor | None, greedy: bool
            ) -> tuple[torch.Tensor, torch.Tensor | None]: ...


class RandomPolicy:
    """Uniform random actions from its own generator (the `algorithm=random` baseline)."""

    def __init__(self, n_actions: int = 5, seed: int = 0):
        self.n_actions = n_actions
        self.generator = torch.Generator().manual_seed(seed)

    def initial_state(self, batch: int, n_agents: int) -> None:
        return None

    def act(self, td: TensorDictBase, state: None, greedy: bool) -> tuple[torch.Tensor, None]:
        b, n = td.get(("agents", "observation")).shape[:2]
        a = torch.randint(0, self.n_actions, (b, n), generator=self.generator)
        return a.to(td.device), None
