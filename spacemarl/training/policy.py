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


class GreedyActorPolicy:
    """A trained recurrent actor as a Policy: argmax actions (greedy) or samples."""

    def __init__(self, actor, generator: torch.Generator | None = None):
        self.actor = actor
        self.generator = generator or torch.Generator().manual_seed(0)

    def initial_state(self, batch: int, n_agents: int) -> torch.Tensor | None:
        return self.actor.initial_state(batch, n_agents)

    @torch.no_grad()
    def act(self, td: TensorDictBase, state: torch.Tensor | None, greedy: bool
            ) -> tuple[torch.Tensor, torch.Tensor | None]:
        agents = td.get("agents")
        is_init = torch.zeros(agents.batch_size[0], dtype=torch.bool, device=td.device)
        logits, state = self.actor.step(agents, state, is_init)
        if greedy:
            return logits.argmax(-1), state
        from spacemarl.training.rollout import sample_categorical
        return sample_categorical(logits, self.generator), state
