"""EnvConfig: the one definition of every environment setting, in physical units (SPEC 1-4)."""
from __future__ import annotations

from dataclasses import dataclass, field, fields

from spacemarl.envs.tasks import get_task, task_names
from spacemarl.errors import ConfigError, check_choice, check_range

DYNAMICS = ("ground", "cw", "cw_j2")
# The built-in tasks (spacemarl/envs/tasks/); validation reads the live registry, task_names().
TASKS = task_names()
INFO_MODES = ("local", "global", "graph")
MOTIONS = ("fixed", "natural")
REWARD_VARIANTS = ("repeated", "piecewise", "single")
REWARD_SHARING = ("team", "individual")
PHYSICS = ("spec", "code_faithful")
# auto: the fused numba kernels on CPU, the torch reference path on other devices
BACKENDS = ("auto", "torch", "numba")


@dataclass
class EnvConfig:
    """Environment settings. Lengths in km, times in s, forces in N, masses in kg."""

    dynamics: str = "cw"
    task: str = "rendezvous"
    n_agents: int = 3
    n_obstacles: int = 3
    info_mode: str = "graph"
    sensing_radius_km: float = 0.5
    goal_sharing: bool = True
    # Observation noise std (in L) per agent, agent k gets noise_sigma[k]; missing entries are 0.
    noise_sigma: list[float] = field(default_factory=list)
    # Type agents with noise_sigma > 0 as `noise_agent` in the entity graph.
    noise_agent_type: bool = False
    goal_motion: str = "fixed"
    obstacle_motion: str = "fixed"
    altitude_km: float = 400.0
    inclination_deg: float = 45.0
    thrust_n: float = 1.0
    mass_kg: float = 18.0
    dt_s: float = 30.0
    length_unit_km: float = 1.0
    time_unit_s: float = 300.0
    episode_length: int = 0  # 0: the task file's episode_length (rendezvous 25, formations 30)
    # Reset distribution: random (SPEC 1) or one the task file offers (rendezvous: crossing).
    scenario: str = "random"
    agent_spawn_km: float = 1.0  # agents U(-a, a)^2
    target_spawn_km: float = 0.8  # goals, landmarks and obstacles U(-a, a)^2
    goal_separation_km: float = 0.3
    agent_separation_km: float = 0.2
    collision_distance_km: float = 0.1
    goal_radius_km: float = 0.05
    formation_radius_km: float = 0.5
    reward_variant: str = "repeated"
    reward_sharing: str = "team"
    goal_bonus: float = 5.0
    collision_penalty: float = 5.0
    # Fuel price (SPEC 6; the thesis ignores fuel): subtracted from an agent's reward per non-null
    # action, in the units of the distance term (L). 0: no fuel cost, as in the thesis.
    fuel_per_burn: float = 0.0
    distance_clip_km: float = 2.0
    physics: str = "spec"
    ground_damping: float = 0.25
    contact_force: float = 100.0
    contact_margin: float = 1e-3
    # Step implementation: fused CPU kernels ("numba"), plain torch ops ("torch"), or "auto".
    backend: str = "auto"

    @property
    def steps_per_episode(self) -> int:
        return self.episode_length or get_task(self.task).episode_length

    @property
    def n_landmarks(self) -> int:
        """Landmark entities, as the task declares (rendezvous: one per agent, cluster 1, trailing 2)."""
        return get_task(self.task).n_landmarks(self.n_agents)

    @property
    def n_entities(self) -> int:
        return self.n_agents + self.n_landmarks + self.n_obstacles

    def describe(self) -> str:
        """One line naming the env, for tables and logs."""
        return f"{self.dynamics}/{self.task}, N={self.n_agents}, M={self.n_obstacles}"

    def noise_per_agent(self) -> list[float]:
        sig = [float(s) for s in self.noise_sigma]
        return sig + [0.0] * (self.n_agents - len(sig))

    def validate(self) -> "EnvConfig":
        """Raise ConfigError naming the first bad key, its value and the valid choices."""
        p = "env."
        check_choice(p + "dynamics", self.dynamics, DYNAMICS)
        check_choice(p + "task", self.task, task_names())
        check_choice(p + "info_mode", self.info_mode, INFO_MODES)
        check_choice(p + "goal_motion", self.goal_motion, MOTIONS)
        check_choice(p + "obstacle_motion", self.obstacle_motion, MOTIONS)
        check_choice(p + "reward_variant", self.reward_variant, REWARD_VARIANTS)
        check_choice(p + "reward_sharing", self.reward_sharing, REWARD_SHARING)
        check_choice(p + "physics", self.physics, PHYSICS)
        check_choice(p + "backend", self.backend, BACKENDS)
        check_range(p + "n_agents", self.n_agents, 1)
        self._check_task()
        check_range(p + "n_obstacles", self.n_obstacles, 0)
        check_range(p + "episode_length", self.episode_length, 0)
        check_range(p + "inclination_deg", self.inclination_deg, 0.0, 180.0)
        check_range(p + "altitude_km", self.altitude_km, 0.0, low_inclusive=False)
        check_range(p + "sensing_radius_km", self.sensing_radius_km, 0.0)
        for key in ("thrust_n", "mass_kg", "dt_s", "length_unit_km", "time_unit_s", "collision_distance_km",
                    "goal_radius_km", "agent_spawn_km", "target_spawn_km", "formation_radius_km", "contact_margin"):
            check_range(p + key, getattr(self, key), 0.0, low_inclusive=False)
        for key in ("goal_separation_km", "agent_separation_km", "goal_bonus", "collision_penalty",
                    "fuel_per_burn", "distance_clip_km", "contact_force"):
            check_range(p + key, getattr(self, key), 0.0)
        check_range(p + "ground_damping", self.ground_damping, 0.0, 1.0)
        if len(self.noise_sigma) > self.n_agents:
            raise ConfigError(f"{p}noise_sigma={list(self.noise_sigma)!r} has {len(self.noise_sigma)} entries; "
                              f"valid: at most n_agents={self.n_agents}")
        for s in self.noise_sigma:
            check_range(p + "noise_sigma[]", float(s), 0.0)
        return self

    def _check_task(self) -> None:
        """What the task file allows: its scenarios, its dynamics models, its own constraints."""
        task = get_task(self.task)
        scenarios = sorted({s for t in task_names() for s in get_task(t).scenarios}, key=lambda s: (s != "random", s))
        check_choice("env.scenario", self.scenario, scenarios)
        if self.scenario not in task.scenarios:
            raise ConfigError(f"env.scenario={self.scenario!r} is not valid for env.task={self.task!r}; choose one "
                              f"of: {', '.join(task.scenarios)}")
        if task.dynamics is not None and self.dynamics not in task.dynamics:
            raise ConfigError(f"env.dynamics={self.dynamics!r} is not valid for env.task={self.task!r}; choose one "
                              f"of: {', '.join(task.dynamics)}")
        task.check(self)

    @classmethod
    def from_kwargs(cls, **kwargs) -> "EnvConfig":
        """Build from keyword arguments, rejecting unknown keys with the list of valid ones."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise ConfigError(f"unknown env setting(s) {unknown}; valid: {', '.join(sorted(names))}")
        return cls(**kwargs).validate()
