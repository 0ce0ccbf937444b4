"""SPEC 7's decision schedule, shared by the asynchronous env families (pure tensor functions).

Each agent i has an interval mu_i (uniform on {1..mu_max}) and is due at t >= next_due_i; with
``max_active: k`` at most k due agents act at a step (those that waited longest first, ties by a
per-world random rank), the others are deferred by one step (still due at t + 1). After an action
at t the agent is next due at t + mu_i (the actual, possibly deferred, step: not the original grid).
Used by :mod:`spacemarl.envs.async_env` and :mod:`spacemarl.envs.rover_tower`.
"""
from __future__ import annotations

import torch


def draw_intervals(shape: tuple[int, ...], mu_max: int, rng: torch.Generator, device: torch.device) -> torch.Tensor:
    """Intervals mu uniform on {1..mu_max}, long, drawn on CPU from ``rng``."""
    return torch.randint(1, mu_max + 1, shape, generator=rng).to(device)


def draw_priority(shape: tuple[int, ...], rng: torch.Generator, device: torch.device) -> torch.Tensor:
    """A random tie order per world (rank 0 first), long [..., N], drawn on CPU from ``rng``."""
    return torch.rand(*shape, generator=rng).argsort(-1).to(device)


def active_agents(t: torch.Tensor, next_due: torch.Tensor, valid: torch.Tensor, rank: torch.Tensor,
                  max_active: int) -> torch.Tensor:
    """The agents acting at step ``t`` [B, 1], bool [B, N].

    Due: ``t >= next_due`` and still ``valid``; with ``0 < max_active < N`` only the ``max_active``
    due agents that waited longest (steps past their due time) act, ties by ``rank``.
    """
    n = next_due.shape[-1]
    due = (t >= next_due) & valid
    if 0 < max_active < n:
        waited = (t - next_due).clamp_min(0)
        score = torch.where(due, waited * n + (n - 1 - rank), -1)
        place = score.argsort(-1, descending=True).argsort(-1)
        due = due & (place < max_active)
    return due


def next_due_after(t: torch.Tensor, next_due: torch.Tensor, active: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
    """The step each agent is next due at after step ``t`` [B, 1]: ``t + mu`` where it acted."""
    return torch.where(active, t + mu, next_due)
