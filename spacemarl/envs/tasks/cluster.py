"""Cluster formation (SPEC 3): one landmark; the targets are the vertices of a regular N-gon of
radius env.formation_radius_km centred on it (the public code centred the polygon on a vertex, a
bug), matched to the agents by the Hungarian algorithm every step.

Reward per agent and step: -(mean matched distance, clipped at env.distance_clip_km) [L],
-collision_penalty per contact, -fuel_per_burn per burn. 30 steps. Success: every agent reached its
matched target at some step. Resets: SPEC 1's random draws.
"""
from __future__ import annotations

import math

import torch

from spacemarl.envs.tasks.base import Step, Task


class Cluster(Task):
    name = "cluster"
    episode_length = 30
    team = {"n_agents": 4, "n_obstacles": 1}
    matching = "hungarian"

    @classmethod
    def n_landmarks(cls, n_agents: int) -> int:
        return 1

    def __init__(self, env) -> None:
        super().__init__(env)
        ang = 2.0 * math.pi * torch.arange(self.n, dtype=torch.float64) / self.n
        radius = self.cfg.formation_radius_km / self.length_km
        self.offsets = (radius * torch.stack([ang.cos(), ang.sin()], -1)).to(self.dtype).to(self.device)

    def targets(self, landmarks: torch.Tensor) -> torch.Tensor:
        return landmarks[:, :1] + self.offsets

    def reward(self, s: Step) -> torch.Tensor:
        return self.with_costs(self.mean_distance_term(s), s)


TASK = Cluster
