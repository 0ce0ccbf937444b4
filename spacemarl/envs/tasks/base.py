"""What a task file declares (:class:`Task`), and the rules tasks share (SPEC 1, 3, 6).

A task is one Task subclass in one file of this folder. It declares

* ``name``, ``episode_length`` and ``team`` (the thesis's team, ``setup=<name>``),
* its landmarks, ``n_landmarks(n_agents)`` (entities after the agents, before the obstacles),
* goals and matching: ``targets(landmarks)`` [B, G, 2] -> [B, N, 2] and ``matching``
  (``fixed``: agent i's goal is target i; ``hungarian``: the assignment of minimum total distance,
  recomputed every step),
* reward terms: ``reward(step)`` [B, N] per agent from a :class:`Step`: its goal term (its own,
  or ``distance_term`` / ``mean_distance_term`` below) ``with_costs`` (collisions, fuel),
* the success test: ``success(episode)`` [B] bool (the ``success_rate`` metric),
* reset constraints: ``reset(env, m)`` [m, E, 4] states (default: SPEC 1's separated uniform
  draws, agents at rest), the ``scenarios``, ``dynamics`` and ``obstacle_motion`` it allows or pins,
  and ``check(cfg)`` for anything else.

Both step backends take goals, rewards and success from here, computed in torch: the numba kernels
compute only task-independent geometry (dynamics, observations, graph, contacts, the distances to
the goals given them and who is within env.goal_radius_km of them: SPEC 6's "reached" for every
task). Lengths are in core units (L), like the env's state.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, NamedTuple

import torch

from spacemarl.envs.matching import Assigner
from spacemarl.envs.sampling import check_packable, placement_dtype, sample_separated

if TYPE_CHECKING:  # pragma: no cover
    from spacemarl.envs.config import EnvConfig
    from spacemarl.envs.satellite_env import SatelliteEnv


class Step(NamedTuple):
    """One step as a reward sees it: per agent [B, N], after the step."""

    goal_dist: torch.Tensor  # distance to its goal [L]
    at_goal: torch.Tensor  # bool: goal_dist < goal radius
    first: torch.Tensor  # bool: at_goal for the first time this episode
    collisions: torch.Tensor  # contacts with other agents and obstacles (float)
    action: torch.Tensor  # long: the action taken
    t: torch.Tensor  # [B] long: steps taken in the episode, this one included

    @property
    def burned(self) -> torch.Tensor:
        """bool [B, N]: a non-null action (a burn)."""
        return self.action > 0


class Episode(NamedTuple):
    """A finished episode as a success test sees it: per agent [B, N]."""

    reached: torch.Tensor  # bool: within the goal radius at some step
    at_goal: torch.Tensor  # bool: within the goal radius at the last step
    last_away: torch.Tensor  # the last step it was outside the goal radius (0: never)
    steps: int  # episode length


class Task:
    """Base class of the task files; an instance holds one env's task constants (core units)."""

    name: ClassVar[str] = ""
    episode_length: ClassVar[int] = 0
    team: ClassVar[dict[str, int]] = {"n_agents": 3, "n_obstacles": 3}
    matching: ClassVar[str] = "fixed"
    scenarios: ClassVar[tuple[str, ...]] = ("random",)  # env.scenario values; "random" is reset()'s default
    dynamics: ClassVar[tuple[str, ...] | None] = None  # allowed env.dynamics (None: all)
    obstacle_motion: ClassVar[str | None] = None  # pins the obstacles' motion (None: env.obstacle_motion)

    @classmethod
    def n_landmarks(cls, n_agents: int) -> int:
        """Landmark entities for a team of ``n_agents``."""
        raise NotImplementedError

    @classmethod
    def check(cls, cfg: EnvConfig) -> None:
        """Constraints on ``cfg`` beyond the generic ones; raise ConfigError naming key, value, valid."""

    def __init__(self, env: SatelliteEnv) -> None:
        """Constants of ``env``'s task, built while the env is: its cfg, units, entity counts, dtype,
        device and linear step (``env.linear``) are set; subclasses add their own after super()."""
        cfg, L = env.cfg, env.units.length_km
        self.cfg, self.n, self.length_km = cfg, env.n_agents, L
        self.dtype, self.device = env.dtype, env.device
        self.distance_clip = cfg.distance_clip_km / L
        self._assign = Assigner(self.n, env.device) if self.matching == "hungarian" else None
        self.check_feasible(env)

    # ------------------------------------------------------------------ goals
    def targets(self, landmarks: torch.Tensor) -> torch.Tensor:
        """Target points [B, N, 2] from the landmark positions [B, G, 2]."""
        raise NotImplementedError

    def goals(self, landmarks: torch.Tensor, agent_pos: torch.Tensor) -> torch.Tensor:
        """Each agent's goal [B, N, 2]: its own target (fixed) or its matched one (hungarian)."""
        tgt = self.targets(landmarks)
        if self._assign is None:
            return tgt
        col = self._assign(torch.cdist(agent_pos, tgt))
        return tgt.gather(1, col.unsqueeze(-1).expand(-1, -1, 2))

    # ------------------------------------------------------------------ reward terms
    def reward(self, s: Step) -> torch.Tensor:
        """Per-agent reward [B, N] of step ``s`` (the env then applies env.reward_sharing)."""
        raise NotImplementedError

    def distance_term(self, s: Step) -> torch.Tensor:
        """-d(i, goal_i) [L]."""
        return -s.goal_dist

    def mean_distance_term(self, s: Step) -> torch.Tensor:
        """-(mean matched distance, clipped at env.distance_clip_km), the same for every agent."""
        return -s.goal_dist.mean(-1, keepdim=True).clamp(max=self.distance_clip).expand_as(s.goal_dist)

    def with_costs(self, r: torch.Tensor, s: Step) -> torch.Tensor:
        """``r`` - env.collision_penalty per contact with another agent or an obstacle (SPEC 3)
        - env.fuel_per_burn per non-null action (SPEC 6; nothing to add while fuel is free)."""
        r = r.add(s.collisions, alpha=-self.cfg.collision_penalty)  # one fused op: this runs every step
        if self.cfg.fuel_per_burn:
            r = r.add(s.burned.to(r.dtype), alpha=-self.cfg.fuel_per_burn)
        return r

    # ------------------------------------------------------------------ success
    def success(self, e: Episode) -> torch.Tensor:
        """bool [B]: every agent reached its goal at some step (SPEC 6, "ever reached")."""
        return e.reached.all(-1)

    # ------------------------------------------------------------------ reset
    def check_feasible(self, env: SatelliteEnv) -> None:
        """Clear error, at construction, when reset() cannot place the entities."""
        cfg, L = self.cfg, self.length_km
        check_packable(env.n_landmarks, cfg.target_spawn_km / L, cfg.goal_separation_km / L, "goals")
        check_packable(env.n_agents + env.n_obstacles, cfg.agent_spawn_km / L, cfg.agent_separation_km / L,
                       "agents and obstacles")

    def reset(self, env: SatelliteEnv, m: int) -> torch.Tensor:
        """[m, E, 4] fresh states (CPU, the env's placement dtype), drawn from ``env.rng``."""
        return env.coasting_states(self.random_positions(env, m))

    def random_positions(self, env: SatelliteEnv, m: int) -> torch.Tensor:
        """SPEC 1 [m, E, 2]: landmarks and obstacles U(-target_spawn, target_spawn)^2, landmarks
        goal_separation from each other and the obstacles; agents U(-agent_spawn, agent_spawn)^2,
        agent_separation from each other and the obstacles."""
        cfg, L, work = self.cfg, self.length_km, placement_dtype(self.dtype)
        n, g, k = env.n_agents, env.n_landmarks, env.n_obstacles
        goal_sep = torch.full((g + k, g + k), cfg.goal_separation_km / L, dtype=torch.float64)
        goal_sep[g:, g:] = 0.0  # obstacles need not avoid each other
        targets = sample_separated(m, g + k, cfg.target_spawn_km / L, goal_sep, env.rng, work)
        agent_sep = torch.full((n, n), cfg.agent_separation_km / L, dtype=torch.float64)
        agents = sample_separated(m, n, cfg.agent_spawn_km / L, agent_sep, env.rng, work, fixed=targets[:, g:],
                                  fixed_separation=cfg.agent_separation_km / L)
        return torch.cat([agents, targets], 1)
