"""Episode replay for the off-policy learners: whole episodes in a TorchRL replay buffer.

Each stored item is one episode [T] (every agent group's entries, ``is_init``, ``done``), so
recurrent learners train on whole sequences with the hidden state reset at the episode start.
Sampling is uniform with replacement (TorchRL's ``RandomSampler``) from the buffer's own
generator; the oldest episodes are overwritten first (round-robin writer).
"""
from __future__ import annotations

from typing import Any, Callable

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, RandomSampler, ReplayBuffer


class EpisodeReplay:
    """``capacity`` episodes; :meth:`sample` draws ``batch_episodes`` of them (a TensorDict [batch, T])."""

    def __init__(self, capacity: int, batch_episodes: int, seed: int, device: torch.device | str = "cpu"):
        self.generator = torch.Generator().manual_seed(seed)
        self.capacity, self.batch_episodes = capacity, batch_episodes
        self.buffer = ReplayBuffer(storage=LazyTensorStorage(capacity, device=device), sampler=RandomSampler(),
                                   batch_size=batch_episodes, generator=self.generator)
        self._reward_moments: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}

    def __len__(self) -> int:
        return len(self.buffer)

    def extend(self, episodes: TensorDict, groups: list[str],
               reward_sample: Callable[[TensorDict], tuple[torch.Tensor, torch.Tensor]] | None = None) -> None:
        """Add the episodes [B, T] and refresh the per-group reward moments over the buffer's contents:
        over ``reward_sample(group data)`` = (rewards, mask) [E, T, N], the rewards the learner trains on
        (default: the stored rewards at ``valid`` entries)."""
        self.buffer.extend(episodes)
        stored = self.buffer.storage[: len(self.buffer)]  # a view: no copy of the stored observations
        for g in groups:
            gd = stored.get(g)
            r, mask = (gd.get("reward").squeeze(-1), gd.get("valid")) if reward_sample is None else reward_sample(gd)
            r = r[mask]
            mean = r.mean() if r.numel() else torch.zeros((), dtype=r.dtype)
            self._reward_moments[g] = (mean, r.std() if r.numel() > 1 else torch.ones((), dtype=r.dtype))

    def sample(self) -> TensorDict:
        return self.buffer.sample()

    def reward_moments(self, group: str) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, std) of the received per-agent rewards of ``group`` held in the buffer (marlbenchmark's normaliser)."""
        return self._reward_moments[group]

    def state_dict(self) -> dict[str, Any]:
        """The stored episodes (in storage order, without the unfilled slots), the writer's cursor, the generator."""
        episodes = self.buffer[:] if len(self) else None
        if episodes is not None and len(self) < self.capacity:
            # a view of the preallocated storage, and torch.save writes a view's whole storage: copy the filled part
            episodes = episodes.clone()
        return {"episodes": episodes, "writer": self.buffer._writer.state_dict(),
                "generator": self.generator.get_state(), "reward_moments": dict(self._reward_moments)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.buffer.empty()
        if state["episodes"] is not None:
            self.buffer.extend(state["episodes"])  # a fresh writer fills slots 0..len-1 in this order
        self.buffer._writer.load_state_dict(state["writer"])
        self.generator.set_state(state["generator"])
        self._reward_moments = dict(state["reward_moments"])
