"""Task geometry (SPEC 3): each agent's current goal position from the landmarks."""
from __future__ import annotations

import math

import torch

from spacemarl.envs.matching import Assigner


class TaskTargets:
    """Maps landmark positions [B, G, 2] and agent positions [B, N, 2] to goals [B, N, 2].

    rendezvous: landmark i is agent i's goal. cluster: the vertices of a regular N-gon of radius
    ``formation_radius`` centred on the single landmark. trailing: N points equally spaced on the
    segment between the two landmarks, end points included. Formation targets are assigned to
    agents by minimum total distance (Hungarian matching) at every step.
    """

    def __init__(self, task: str, n_agents: int, formation_radius: float, dtype: torch.dtype,
                 device: torch.device):
        self.task = task
        self.n = n_agents
        if task == "cluster":
            ang = 2.0 * math.pi * torch.arange(n_agents, dtype=torch.float64) / n_agents
            self.offsets = (formation_radius * torch.stack([torch.cos(ang), torch.sin(ang)], -1)).to(dtype).to(device)
        elif task == "trailing":
            frac = torch.full((n_agents,), 0.5, dtype=torch.float64) if n_agents == 1 else \
                torch.linspace(0.0, 1.0, n_agents, dtype=torch.float64)
            self.fractions = frac.to(dtype).to(device).view(1, -1, 1)
        self.assign = Assigner(n_agents, device) if task != "rendezvous" else None

    def targets(self, landmarks: torch.Tensor) -> torch.Tensor:
        """Formation target points [B, N, 2] (rendezvous: the landmarks themselves)."""
        if self.task == "rendezvous":
            return landmarks
        if self.task == "cluster":
            return landmarks[:, :1] + self.offsets
        return landmarks[:, :1] + self.fractions * (landmarks[:, 1:2] - landmarks[:, :1])

    def goals(self, landmarks: torch.Tensor, agent_pos: torch.Tensor) -> torch.Tensor:
        """Each agent's goal [B, N, 2]; for formations, its matched target."""
        tgt = self.targets(landmarks)
        if self.assign is None:
            return tgt
        col = self.assign(torch.cdist(agent_pos, tgt))
        return tgt.gather(1, col.unsqueeze(-1).expand(-1, -1, 2))
