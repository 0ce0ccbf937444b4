"""Hand-designed reset distributions (``EnvConfig.scenario``), beside the default random resets.

``crossing`` (thesis 3.7.5, Figure 3.4): two satellites whose straight start-to-goal paths have
the same length and cross at their midpoints, so that flying straight makes them meet midway.
Every world draws, from the env's own generator (so a fixed seed gives a fixed scenario set):

* the crossing point c ~ U(-centre, centre)^2,
* the path length l ~ U(length_min, length_max) (both satellites),
* the heading of satellite 1, theta ~ U(0, 2 pi), and the crossing angle alpha ~
  U(angle_min, angle_max) (satellite 2 flies along theta + alpha),

then satellite k starts at c - l/2 u_k and its goal is c + l/2 u_k. Obstacles, if any, are drawn
as usual (U(-target_spawn, target_spawn)^2), away from the four points.
"""
from __future__ import annotations

import math

import torch

from spacemarl.errors import ConfigError

SCENARIOS = ("random", "crossing")
# crossing geometry in km / degrees (chosen so that all four points stay inside the 2 x 2 km arena
# and start and goal separations exceed the 0.2 / 0.3 km reset separations of SPEC 1)
CROSSING = {"centre_km": 0.2, "length_min_km": 1.0, "length_max_km": 1.4, "angle_min_deg": 60.0,
            "angle_max_deg": 120.0}


def check_scenario(scenario: str, n_agents: int, task: str) -> None:
    if scenario == "crossing" and (n_agents != 2 or task != "rendezvous"):
        raise ConfigError(f"env.scenario=crossing needs env.n_agents=2 and env.task=rendezvous, got "
                          f"n_agents={n_agents}, task={task!r}")


def crossing_points(m: int, generator: torch.Generator, dtype: torch.dtype, device: torch.device,
                    length_unit_km: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    """(starts [m, 2, 2], goals [m, 2, 2]) of ``m`` crossing scenarios, in core length units."""
    g = CROSSING
    u = torch.rand(m, 5, generator=generator, dtype=dtype, device=device)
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
