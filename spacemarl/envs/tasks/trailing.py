"""Trailing formation (SPEC 3): two landmarks; the targets are N points equally spaced on the
segment between them, end points included (one agent: the midpoint), matched to the agents by the
Hungarian algorithm every step.

Reward per agent and step: -(mean matched distance, clipped at env.distance_clip_km) [L],
-collision_penalty per contact, -fuel_per_burn per burn. 30 steps. Success: every agent reached its
matched target at some step. Resets: SPEC 1's random draws.
"""
from __future__ import annotations

import torch

from spacemarl.envs.tasks.base import Step, Task


class Trailing(Task):
    name = "trailing"
    episode_length = 30
    team = {"n_agents": 3, "n_obstacles": 2}
    matching = "hungarian"

    @classmethod
    def n_landmarks(cls, n_agents: int) -> int:
        return 2

    def __init__(self, env) -> None:
        super().__init__(env)
        frac = torch.full((self.n,), 0.5, dtype=torch.float64) if self.n == 1 else \
            torch.linspace(0.0, 1.0, self.n, dtype=torch.float64)
        self.fractions = frac.to(self.dtype).to(self.device).view(1, -1, 1)

    def targets(self, landmarks: torch.Tensor) -> torch.Tensor:
        return landmarks[:, :1] + self.fractions * (landmarks[:, 1:2] - landmarks[:, :1])

    def reward(self, s: Step) -> torch.Tensor:
        return self.with_costs(self.mean_distance_term(s), s)


TASK = Trailing
