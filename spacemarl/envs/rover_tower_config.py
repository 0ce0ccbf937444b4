"""Rover-Tower's settings (``env=rover_tower``, SPEC 7), their validation and the env's constants;
the env itself is :mod:`spacemarl.envs.rover_tower`."""
from __future__ import annotations

from dataclasses import dataclass

from spacemarl.errors import ConfigError, check_choice, check_range

MODES = ("sync", "async")
MU_RESAMPLE = ("episode", "action")
BETWEEN_DECISIONS = ("drop", "accumulate")
GROUPINGS = ("classes", "single")
INFO_MODES = ("local", "graph")
N_MESSAGES = 5  # MAAC scenario: world.dim_c = 5
N_ACTIONS = 5  # MPE discrete movement: no-op, +x, -x, +y, -y
# SPEC 7 silent: which of SPEC 6's names: success, T and f_comm (Table 4.3), success_end and the reward
# beside them; collisions, delta-v, distance, burns and connectivity are left out (no collisions in this
# task, thesis 703; no fuel, no graph)
METRIC_NAMES = ("success_rate", "success_end_rate", "episode_fraction", "reward", "reward_per_agent",
                "comm_frequency")
SUCCESS, SUCCESS_END, EPISODE_FRACTION, REWARD, REWARD_PER_AGENT, COMM = range(len(METRIC_NAMES))


@dataclass
class RoverTowerConfig:
    """Rover-Tower settings (``env=rover_tower``); defaults are SPEC 7's."""

    n_pairs: int = 4  # rovers = towers = n_pairs
    n_landmarks: int = 6
    mode: str = "sync"  # sync: every agent acts every step; async: SPEC 7 intervals
    episode_length: int = 0  # 0: SPEC 7's, 25 (sync) or 125 (async)
    # MPE physics (MAAC envs/mpe_scenarios/multi_speaker_listener.py: accel 1.5, max_speed 1.0,
    # initial_mass 1.0; MPE core.World: dt 0.1, damping 0.25)
    dt: float = 0.1
    damping: float = 0.25
    max_speed: float = 1.0
    accel: float = 1.5
    # MAAC's fork applies accel twice (effective accel^2 = 2.25). SPEC 7 silent: on the default: chosen
    # off (SPEC 7's accel 1.5); note that 25 steps at accel 1.5 bound S% near 0.35 (tests/envs/test_rover_tower.py)
    accel_quirk: bool = False
    goal_threshold_sq: float = 0.1725  # MAAC: dist^2 < (0.075 + 0.04) * 1.5
    goal_bonus: float = 10.0
    # SPEC 7 silent: the rovers' and towers' start: MAAC's reset_world, U[-1, 1]^2 at rest, as the landmarks
    # (the towers' positions enter no observation; kept for rendering and the tests)
    arena: float = 1.0
    # async mode (SPEC 7, as env=async_satellite)
    mu_max: int = 5
    mu_resample: str = "episode"
    # SPEC 7 silent: max_active counts rovers and towers together (one schedule over the 2 n agents)
    max_active: int = 0  # at most this many agents act at a step; 0: no limit
    between_decisions: str = "drop"  # an agent's rewards between its decisions: drop or accumulate
    # classes: groups ``rovers`` and ``towers`` (their own specs, per-class networks as MAAC's); single:
    # one group ``agents`` of the 2n agents (rovers first), each observation in one block layout
    # [is_rover, is_tower, rover block, tower block] (the other class's block zero): one network for both
    # classes, as AsyncCoMARL on Rover-Tower (thesis 714)
    groups: str = "classes"
    # local: each agent's own SPEC 7 observation. graph (needs groups=single): also each agent's graph
    # over the 2n agents, one edge from its partner when both act at t (the pair channel f_comm counts).
    # SPEC 7 silent: what a node carries: the sender's own observation (its block layout), as InforMARL's
    # agent nodes carry the agent's own state; node type "agent", edge distance 0 (no geometry here)
    info_mode: str = "local"

    @property
    def steps_per_episode(self) -> int:
        return self.episode_length or (25 if self.mode == "sync" else 125)

    @property
    def n_agents(self) -> int:
        return 2 * self.n_pairs

    def describe(self) -> str:
        s = f"rover_tower/{self.mode}, pairs={self.n_pairs}, T={self.steps_per_episode}"
        if self.mode == "async":
            s += f", mu<={self.mu_max}" + (f", k={self.max_active}" if self.max_active else "")
        s += ", one group" if self.groups == "single" else ""
        s += ", graph" if self.info_mode == "graph" else ""
        return s + (", accel_quirk" if self.accel_quirk else "")

    def validate(self) -> "RoverTowerConfig":
        p = "env."
        check_choice(p + "mode", self.mode, MODES)
        check_range(p + "n_pairs", self.n_pairs, 1)
        check_range(p + "n_landmarks", self.n_landmarks, 1)
        check_range(p + "episode_length", self.episode_length, 0)
        for key in ("dt", "max_speed", "accel", "arena", "goal_threshold_sq"):
            check_range(p + key, getattr(self, key), 0.0, low_inclusive=False)
        check_range(p + "damping", self.damping, 0.0, 1.0)
        check_choice(p + "accel_quirk", self.accel_quirk, (False, True))
        check_range(p + "mu_max", self.mu_max, 1)
        check_choice(p + "mu_resample", self.mu_resample, MU_RESAMPLE)
        check_range(p + "max_active", self.max_active, 0)
        check_choice(p + "between_decisions", self.between_decisions, BETWEEN_DECISIONS)
        check_choice(p + "groups", self.groups, GROUPINGS)
        check_choice(p + "info_mode", self.info_mode, INFO_MODES)
        if self.info_mode == "graph" and self.groups != "single":
            raise ConfigError(f"env.info_mode='graph' needs env.groups='single' (one node layout for rovers and "
                              f"towers), got env.groups={self.groups!r}; valid groups: {', '.join(GROUPINGS)}")
        if self.mode == "sync":
            for key, default in (("mu_max", 5), ("mu_resample", "episode"), ("max_active", 0),
                                 ("between_decisions", "drop")):
                if getattr(self, key) != default:
                    raise ConfigError(f"env.{key}={getattr(self, key)!r} is a setting of env.mode=async; "
                                      f"env.mode=sync needs env.{key}={default!r} (valid modes: {', '.join(MODES)})")
        return self
