"""The policy interface used by rollouts and evaluation, for envs with one or several agent groups.

A policy acts on an env tensordict (batch [B]) whose agent groups are the env's ``group_map``
keys (``"agents"`` for the satellite env): ``act`` returns a TensorDict [B] holding, per group,
``action`` [B, N_g] and whatever the learner wants recorded with it (log-probabilities,
recurrent states), plus the new recurrent state.
"""
from __future__ import annotations

from typing import Any, Protocol

import torch
from tensordict import TensorDict, TensorDictBase


class Policy(Protocol):
    """Maps an observation tensordict [B] and a recurrent state to per-group actions."""

    def initial_state(self, td: TensorDictBase) -> Any: ...

    def act(self, td: TensorDictBase, state: Any, greedy: bool, is_init: torch.Tensor | None = None
            ) -> tuple[TensorDict, Any]: ...


def n_actions_of(env, group: str) -> int:
    """Number of discrete actions of ``group`` (its action spec's ``n``)."""
    spec = env.full_action_spec[group, "action"]
    n = getattr(spec, "n", None)
    if n is None:
        n = getattr(getattr(spec, "space", None), "n", None)
    if n is None:
        raise ValueError(f"group {group!r} has no discrete action spec (got {type(spec).__name__})")
    return int(n)


class RandomPolicy:
    """Uniform random actions from its own generator (the `algorithm=random` baseline)."""

    def __init__(self, n_actions: dict[str, int], seed: int = 0):
        self.n_actions = n_actions
        self.generator = torch.Generator().manual_seed(seed)

    def initial_state(self, td: TensorDictBase) -> None:
        return None

    def act(self, td: TensorDictBase, state: None, greedy: bool, is_init: torch.Tensor | None = None
            ) -> tuple[TensorDict, None]:
        out = {}
        for g, k in self.n_actions.items():
            b, n = td.get((g, "observation")).shape[:2]
            out[g] = {"action": torch.randint(0, k, (b, n), generator=self.generator).to(td.device)}
        return TensorDict(out, batch_size=td.batch_size, device=td.device), None


def sample_categorical(logits: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Sample from Categorical(logits) with an explicit generator (Gumbel-max)."""
    u = torch.rand(logits.shape, generator=generator, dtype=logits.dtype, device=logits.device)
    return (logits - (-(u.clamp_min(1e-20)).log()).log()).argmax(-1)


class ActorPolicy:
    """Recurrent actors (one per group) as a Policy: argmax actions (greedy) or samples.

    When sampling, the record holds ``sample_log_prob`` and ``actor_h`` (the state before the step).
    """

    def __init__(self, actors: dict[str, torch.nn.Module], generator: torch.Generator | None = None):
        self.actors = actors
        self.generator = generator

    def initial_state(self, td: TensorDictBase) -> dict[str, torch.Tensor]:
        return {g: a.initial_state(td.batch_size[0], td.get((g, "observation")).shape[1], device=td.device)
                for g, a in self.actors.items()}

    @torch.no_grad()
    def act(self, td: TensorDictBase, state: dict[str, torch.Tensor], greedy: bool,
            is_init: torch.Tensor | None = None) -> tuple[TensorDict, dict[str, torch.Tensor]]:
        if is_init is None:
            is_init = torch.zeros(td.batch_size[0], dtype=torch.bool, device=td.device)
        out, new_state = {}, {}
        for g, actor in self.actors.items():
            logits, new_state[g] = actor.step(td.get(g), state[g], is_init)
            if greedy:
                out[g] = {"action": logits.argmax(-1)}
            else:
                gen = self.generator or torch.Generator(device=logits.device).manual_seed(0)
                action = sample_categorical(logits, gen)
                logp = torch.log_softmax(logits, -1).gather(-1, action.unsqueeze(-1)).squeeze(-1)
                out[g] = {"action": action, "sample_log_prob": logp, "actor_h": state[g]}
        return TensorDict(out, batch_size=td.batch_size, device=td.device), new_state
