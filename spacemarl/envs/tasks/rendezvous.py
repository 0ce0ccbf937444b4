"""Rendezvous (SPEC 3): each agent has its own goal landmark.

Reward per agent and step: -d(i, goal_i) [L]; +goal_bonus while within the goal radius instead of
the distance term (``env.reward_variant``: ``repeated`` every step at the goal, ``piecewise``
goal_bonus on first arrival then a tenth of it, ``single`` goal_bonus once); -collision_penalty
per contact; -fuel_per_burn per burn. 25 steps. Success: every agent reached its goal at some step.

Resets: SPEC 1's random draws, or ``env.scenario=crossing`` (thesis 3.7.5, Figure 3.4, Table 3.5):
two satellites whose straight start-to-goal paths have the same length and cross at their
midpoints, so that flying straight makes them meet midway. Every world draws, from the env's
generator (a fixed seed gives a fixed scenario set), the crossing point c ~ U(-centre, centre)^2,
the path length l ~ U(length_min, length_max) (both satellites), the heading of satellite 1,
theta ~ U(0, 2 pi), and the crossing angle alpha ~ U(angle_min, angle_max) (satellite 2 flies along
theta + alpha); satellite k starts at c - l/2 u_k and its goal is c + l/2 u_k. Obstacles, if any,
are drawn U(-target_spawn, target_spawn)^2, agent_separation away from the four points.
"""
from __future__ import annotations

import math

import torch

from spacemarl.envs.sampling import placement_dtype, sample_separated
from spacemarl.envs.tasks.base import Step, Task
from spacemarl.errors import ConfigError

# crossing geometry in km / degrees (all four points stay inside the 2 x 2 km arena, and start and
# goal separations exceed the 0.2 / 0.3 km reset separations of SPEC 1)
CROSSING = {"centre_km": 0.2, "length_min_km": 1.0, "length_max_km": 1.4, "angle_min_deg": 60.0,
            "angle_max_deg": 120.0}


class Rendezvous(Task):
    name = "rendezvous"
    episode_length = 25
    team = {"n_agents": 3, "n_obstacles": 3}
    scenarios = ("random", "crossing")
    _bonus: torch.Tensor | None = None

    @classmethod
    def n_landmarks(cls, n_agents: int) -> int:
        return n_agents  # landmark i is agent i's goal

    @classmethod
    def check(cls, cfg) -> None:
        if cfg.scenario == "crossing" and cfg.n_agents != 2:
            raise ConfigError(f"env.scenario=crossing needs env.n_agents=2 and env.task=rendezvous, got "
                              f"n_agents={cfg.n_agents}, task={cfg.task!r}")

    def targets(self, landmarks: torch.Tensor) -> torch.Tensor:
        return landmarks

    def reward(self, s: Step) -> torch.Tensor:
        return self.with_costs(self.arrival_term(s), s)

    def arrival_term(self, s: Step) -> torch.Tensor:
        """+goal_bonus (per env.reward_variant) while within the goal radius, else -d(i, goal_i)."""
        bonus_value, variant = self.cfg.goal_bonus, self.cfg.reward_variant
        if variant == "repeated":
            if self._bonus is None or self._bonus.shape != s.goal_dist.shape:
                self._bonus = torch.full_like(s.goal_dist, bonus_value)  # made once: this runs every step
            bonus = self._bonus
        else:
            later = 0.1 * bonus_value if variant == "piecewise" else 0.0
            bonus = torch.full_like(s.goal_dist, later).masked_fill_(s.first, bonus_value)
        return torch.where(s.at_goal, bonus, self.distance_term(s))

    def reset(self, env, m: int) -> torch.Tensor:
        if self.cfg.scenario != "crossing":
            return super().reset(env, m)
        cfg, L, work = self.cfg, self.length_km, placement_dtype(self.dtype)
        starts, goals = crossing_points(m, env.rng, work, L)
        k = env.n_obstacles
        obstacles = sample_separated(m, k, cfg.target_spawn_km / L, torch.zeros(k, k), env.rng, work,
                                     fixed=torch.cat([starts, goals], 1), fixed_separation=cfg.agent_separation_km / L)
        return env.coasting_states(torch.cat([starts, goals, obstacles], 1))


def crossing_points(m: int, generator: torch.Generator, dtype: torch.dtype,
                    length_unit_km: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """(starts [m, 2, 2], goals [m, 2, 2]) of ``m`` crossing scenarios (CPU), in core length units."""
    g = CROSSING
    u = torch.rand(m, 5, generator=generator, dtype=dtype)
    centre = (2.0 * u[:, :2] - 1.0) * g["centre_km"]
    length = g["length_min_km"] + u[:, 2] * (g["length_max_km"] - g["length_min_km"])
    theta = 2.0 * math.pi * u[:, 3]
    alpha = math.radians(g["angle_min_deg"]) + u[:, 4] * math.radians(g["angle_max_deg"] - g["angle_min_deg"])
    heading = torch.stack([theta, theta + alpha], 1)  # [m, 2]
    direction = torch.stack([heading.cos(), heading.sin()], -1)  # [m, 2, 2]
    half = (0.5 * length).view(m, 1, 1) * direction
    starts = centre.unsqueeze(1) - half
    goals = centre.unsqueeze(1) + half
    return starts / length_unit_km, goals / length_unit_km


TASK = Rendezvous
