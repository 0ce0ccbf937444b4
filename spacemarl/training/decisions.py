"""An agent's decisions in an asynchronous env (SPEC 7), for the off-policy learners: where its next live
step is, the value there (one discount per decision), and the semi-MDP reward of each decision.
``live`` [E, T, N] = ``valid & active`` throughout; in a synchronous env every step is live and these
reduce to the one-step forms.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase


def next_live_index(live: torch.Tensor) -> torch.Tensor:
    """live [E, T, N] -> for each step the index of the agent's next live step after it, T where none."""
    t = live.shape[1]
    steps = torch.arange(t, device=live.device).view(1, t, 1)
    idx = torch.where(live, steps, torch.full_like(steps, t))
    suffix_min = idx.flip(1).cummin(1).values.flip(1)  # first live step at or after t
    return torch.cat([suffix_min[:, 1:], torch.full_like(suffix_min[:, :1], t)], 1)


def at_next_decision(value: torch.Tensor, live: torch.Tensor, batch: TensorDictBase,
                     valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Bootstrapping from each agent's next live step (SPEC 7: one discount per decision).

    ``value`` [E, T, N]: the bootstrap value at every step; ``live`` [E, T, N]: valid & active; ``valid``
    [E, T, N]. Returns (value at the agent's next live step t' [E, T, N], has_next, has_target): where no
    t' follows, an agent that is finished (not valid at the end) or an episode that terminated has the
    target r alone; an episode cut by the time limit has no target there. In a synchronous env (every
    step live) t' = t + 1, the one-step target.
    """
    t = live.shape[1]
    nxt = next_live_index(live)
    has_next = nxt < t
    future = value.gather(1, nxt.clamp(max=t - 1))
    finished = ~valid[:, -1]  # [E, N]
    terminated = batch.get("terminated")[:, -1:]  # [E, 1]
    return future, has_next, has_next | (finished | terminated).unsqueeze(1)


def decision_sums(reward: torch.Tensor, received: torch.Tensor, live: torch.Tensor) -> torch.Tensor:
    """Raw per-decision rewards [E, T, N]: at each live step the reward there plus the rewards ``received``
    after it and before the agent's next live step (or the episode's end), undiscounted; 0 at other steps.
    Rewards before an agent's first decision belong to none."""
    r = torch.where(received, reward, torch.zeros_like(reward))
    between = torch.where(live, torch.zeros_like(r), r).cumsum(1)  # C[t]: carried rewards up to t
    last = (next_live_index(live) - 1).clamp(max=r.shape[1] - 1)  # the step before the next decision
    carried = between.gather(1, last) - between  # sum over (t, next decision)
    return torch.where(live, r + carried, torch.zeros_like(r))
