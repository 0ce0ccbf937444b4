"""Structured run configuration: the one source of truth for every setting.

Hydra YAML files under ``spacemarl/conf/`` only choose group options and override these defaults.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from spacemarl.envs.config import DYNAMICS, INFO_MODES, EnvConfig
from spacemarl.envs.tasks import get_task, task_names
from spacemarl.errors import ConfigError, check_choice, check_range

MODELS = ("graph", "mlp")
GRAPH_BACKENDS = ("dense", "pyg")
GRAPH_ENCODERS = ("transformer", "mean")
ACTOR_SHARING = ("shared", "individual")
LOGGERS = ("csv", "wandb", "tensorboard")


@dataclass
class ModelConfig:
    """Network shapes (SPEC 5)."""

    name: str = "graph"
    hidden: int = 64
    recurrent: bool = True
    type_embed_dim: int = 3
    graph_hidden: int = 16
    graph_heads: int = 3
    graph_layers: int = 2
    graph_backend: str = "dense"
    critic_global_state: bool = False
    # SPEC 7 / thesis chapter 4 (AsyncCoMARL, +method=asynccomarl). transformer: SPEC 5's UniMP layers;
    # mean: an MLP on the mean of the neighbours' node features (Table 4.4's "MARL" variant).
    graph_encoder: str = "transformer"
    # shared: one actor for every agent; individual: each agent its own MLP + GRU + head (thesis 577)
    actor_sharing: str = "shared"
    critic_own_observation: bool = False  # graph critic: [X_agg, own observation] (AsyncCoMARL)
    # graph critic also takes the agent's own one-hot action (thesis 575); an action-conditioned
    # baseline biases PPO's gradient (SPEC 7), so it is off by default
    critic_uses_action: bool = False
    # model=mlp: LayerNorm over the actor's and critic's input (MAPPO's use_feature_normalization;
    # asyncMAPPO, thesis Table B.1). Scale-invariant per input: it hides the distance scale of a
    # short observation (measured for the off-policy learners, spacemarl/training/offpolicy.py).
    feature_normalization: bool = False


@dataclass
class BudgetConfig:
    """How long to train and how thoroughly to evaluate."""

    name: str = "quick"
    total_frames: int = 400_000  # env steps = world steps, summed over parallel worlds
    num_envs: int = 64
    eval_episodes: int = 100
    eval_every: int = 25  # iterations between evaluations
    checkpoint_every: int = 25  # iterations between checkpoints
    checkpoint_minutes: float = 10.0  # also checkpoint once this much wall time has passed since the last (0: off)
    transfer_frames: int = 0  # ground pre-training before the space run (+experiment=transfer)
    seeds: int = 1  # seeds per cell of a table multirun (conf/experiment/table*.yaml), unless `seeds` is set


@dataclass
class LoggerConfig:
    backends: list[str] = field(default_factory=lambda: ["csv"])
    wandb_project: str = "spacemarl"
    wandb_mode: str = "auto"  # auto: online only when an account is configured, else offline
    progress_bar: bool = True


@dataclass
class CollectorConfig:
    """Where training data are collected (spacemarl.training.collector)."""

    backend: str = "direct"  # direct: one batched env here; process | ray: TorchRL collectors over `workers` envs
    workers: int = 1  # process | ray: envs of budget.num_envs / workers worlds each
    ray_address: str = ""  # ray: "" starts a local Ray (127.0.0.1); else the cluster to join


@dataclass
class RunConfig:
    # env: the config dataclass of an env family (EnvConfig: satellite); algorithm: the config
    # dataclass of a registered algorithm (spacemarl.algorithms); both chosen by their group.
    env: Any = MISSING
    algorithm: Any = MISSING
    model: ModelConfig = field(default_factory=ModelConfig)
    budget: BudgetConfig = field(default_factory=BudgetConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    experiment: str = "default"
    entry: str = "train"  # train | evaluate | game.<table>
    seed: int = 0
    eval_seed: int = 12345
    device: str = "cpu"
    threads: int = 0  # torch threads; 0: all cores
    resume: bool = False
    init_from: str = ""  # checkpoint whose actor and critic weights start this run
    pretrain_dynamics: str = ""  # e.g. "ground": first train budget.transfer_frames there, then transfer
    run_dir: str = "."
    # Table multiruns (conf/experiment/table*.yaml): seeds per cell (0: budget.seeds).
    seeds: int = 0
    # +experiment=fig3_3 only: "thesis" (the figure's seven curves) or "all" (also QMIX and MATD3).
    methods: str = ""
    # After training, also evaluate the policy with these team sizes (summary.json "eval_n_agents").
    eval_n_agents: list[int] = field(default_factory=list)
    # After training, also write per-agent / per-class metrics (summary.json "detail") and one row per
    # evaluation episode (eval_episodes.json).
    eval_detail: bool = False


def validate(cfg: RunConfig) -> RunConfig:
    """Cross-field checks that a single dataclass field cannot express."""
    cfg.env.validate()
    from spacemarl.algorithms import algorithm_entry
    cls, config_cls = algorithm_entry(cfg.algorithm.name)
    if not isinstance(cfg.algorithm, config_cls):
        raise ConfigError(f"algorithm={cfg.algorithm.name!r} takes a {config_cls.__name__}, got "
                          f"{type(cfg.algorithm).__name__}; choose the algorithm with its group (algorithm=name)")
    check_choice("model", cfg.model.name, MODELS)
    check_choice("model.graph_backend", cfg.model.graph_backend, GRAPH_BACKENDS)
    check_choice("model.graph_encoder", cfg.model.graph_encoder, GRAPH_ENCODERS)
    check_choice("model.actor_sharing", cfg.model.actor_sharing, ACTOR_SHARING)
    if cfg.model.name != "graph":
        for key, default in (("graph_encoder", "transformer"), ("critic_own_observation", False),
                             ("critic_uses_action", False)):
            if getattr(cfg.model, key) != default:
                raise ConfigError(f"model.{key}={getattr(cfg.model, key)!r} is a setting of model=graph; "
                                  f"model={cfg.model.name} needs model.{key}={default!r}")
    if cfg.model.feature_normalization and cfg.model.name != "mlp":
        raise ConfigError(f"model.feature_normalization=true is a setting of model=mlp, not model={cfg.model.name}")
    if cfg.model.graph_encoder == "mean" and cfg.model.graph_backend != "dense":
        raise ConfigError(f"model.graph_encoder=mean has no graph_backend; got model.graph_backend="
                          f"{cfg.model.graph_backend!r}, valid: dense (the default)")
    if cfg.model.actor_sharing == "individual" and any(m != cfg.env.n_agents for m in cfg.eval_n_agents):
        raise ConfigError(f"eval_n_agents={list(cfg.eval_n_agents)} needs one actor for every team size; "
                          f"model.actor_sharing=individual has one per agent of n_agents={cfg.env.n_agents}")
    for b in cfg.logger.backends:
        check_choice("logger.backends[]", b, LOGGERS)
    check_choice("logger.wandb_mode", cfg.logger.wandb_mode, ("auto", "online", "offline", "disabled"))
    check_range("budget.total_frames", cfg.budget.total_frames, 1)
    if cfg.pretrain_dynamics:
        check_choice("pretrain_dynamics", cfg.pretrain_dynamics, DYNAMICS)
        check_range("budget.transfer_frames", cfg.budget.transfer_frames, 1)
    check_range("budget.num_envs", cfg.budget.num_envs, 1)
    check_range("budget.eval_episodes", cfg.budget.eval_episodes, 1)
    check_range("budget.eval_every", cfg.budget.eval_every, 1)
    check_range("budget.checkpoint_every", cfg.budget.checkpoint_every, 1)
    check_range("budget.checkpoint_minutes", cfg.budget.checkpoint_minutes, 0.0)
    cls.validate(cfg)
    from spacemarl.training.collector import validate_collector
    validate_collector(cfg, cls.trains, cls.remote_collection)
    check_range("seeds", cfg.seeds, 0)
    if cfg.methods:
        if cfg.experiment != "fig3_3":
            raise ConfigError(f"methods={cfg.methods!r} is a setting of +experiment=fig3_3 only, this run is "
                              f"experiment={cfg.experiment!r}")
        check_choice("methods", cfg.methods, tuple(FIG3_3_METHODS))
    for m in cfg.eval_n_agents:
        check_range("eval_n_agents[]", m, 1)
    if cfg.eval_n_agents and cfg.model.name == "mlp" and cfg.env.info_mode == "global" \
            and any(m != cfg.env.n_agents for m in cfg.eval_n_agents):
        raise ConfigError(f"eval_n_agents={list(cfg.eval_n_agents)} needs a policy that takes any team size "
                          "(model=graph or info_mode=local); info_mode=global observations grow with n_agents")
    return cfg


BUDGETS = {
    "smoke": BudgetConfig(name="smoke", total_frames=3_200, num_envs=32, eval_episodes=8, eval_every=2,
                          checkpoint_every=2, transfer_frames=1_600, seeds=1),
    # transfer_frames: a tenth of the space run, as at budget=thesis (200,000 of 2,000,000)
    "quick": BudgetConfig(name="quick", transfer_frames=40_000, seeds=2),
    "thesis": BudgetConfig(name="thesis", total_frames=2_000_000, num_envs=128, eval_episodes=100,
                           eval_every=50, checkpoint_every=50, transfer_frames=200_000, seeds=5),
}

# Learner variants of the thesis's comparisons (Table 3.1, Figure 3.3, Table 3.4): `method=<name>`
# (conf/method/<name>.yaml) sets the algorithm, the model, the information mode and the ground
# pre-training together.


def setups() -> dict[str, dict]:
    """`setup=<name>`: each registered task with its team (thesis Table 3.4's, declared by the task file)."""
    return {name: {"task": name, **get_task(name).team} for name in task_names()}


SETUPS = setups()  # the built-in tasks' (register_configs reads the registry again)


def _seed_list(seeds, budget_seeds) -> str:
    """``${spacemarl_seeds:${seeds},${budget.seeds}}`` -> "0,1,...": the seed sweep of a table multirun."""
    n = int(seeds) or int(budget_seeds)
    if n < 1:
        raise ConfigError(f"seeds={seeds} (budget.seeds={budget_seeds}); valid: an integer >= 1")
    return ",".join(str(i) for i in range(n))


# +experiment=fig3_3's method sets (methods=...): the thesis figure's curves, and those plus the two
# learners the thesis tried and left out as poor (thesis line 310).
FIG3_3_METHODS = {"thesis": ("spacemarl", "spacemarl_transfer", "rmappo_global", "rmappo_local", "vdn", "rmaddpg",
                             "dgn")}
FIG3_3_METHODS["all"] = FIG3_3_METHODS["thesis"] + ("qmix", "matd3")


def _fig3_3_methods(methods) -> str:
    """``${spacemarl_fig3_3_methods:${methods}}`` -> "spacemarl,...": the method sweep of fig3_3."""
    key = str(methods) or "thesis"
    check_choice("methods", key, tuple(FIG3_3_METHODS))
    return ",".join(FIG3_3_METHODS[key])


def _cores() -> int:
    """CPU cores this process may use (affinity / cgroup aware where the OS says so)."""
    import os
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return os.cpu_count() or 1


def register_resolvers() -> None:
    from omegaconf import OmegaConf
    OmegaConf.register_new_resolver("spacemarl_seeds", _seed_list, replace=True)
    OmegaConf.register_new_resolver("spacemarl_cores", _cores, replace=True)
    OmegaConf.register_new_resolver("spacemarl_fig3_3_methods", _fig3_3_methods, replace=True)


# env options (``env=...``) whose family has no ``task`` field: the CLI drops the default task for them
TASKLESS_ENVS = ("rover_tower",)


def register_configs() -> None:
    """Register the schema and every group option in Hydra's ConfigStore."""
    cs = ConfigStore.instance()
    cs.store(name="base", node=RunConfig)
    for d in DYNAMICS:  # the satellite env family, one option per dynamics model
        cs.store(group="env", name=d, node=EnvConfig(dynamics=d))
    # the asynchronous Cooperative Navigation family (SPEC 7): env=async_satellite
    from spacemarl.envs.async_env import AsyncEnvConfig
    cs.store(group="env", name="async_satellite", node=AsyncEnvConfig())
    # Rover-Tower (SPEC 7, the MAAC scenario; its own family): env=rover_tower
    from spacemarl.envs.rover_tower import RoverTowerConfig
    cs.store(group="env", name="rover_tower", node=RoverTowerConfig())
    for t in task_names():
        cs.store(group="task", name=t, node={"task": t}, package="env")
    for m in INFO_MODES:
        cs.store(group="info_mode", name=m, node={"info_mode": m}, package="env")
    from spacemarl.algorithms import config_classes
    for schema, config_cls in config_classes().items():  # conf/algorithm/<name>.yaml build on these
        cs.store(group="algorithm", name=schema, node=config_cls)
    cs.store(group="model", name="graph", node=ModelConfig(name="graph"))
    cs.store(group="model", name="mlp", node=ModelConfig(name="mlp"))
    for name, b in BUDGETS.items():
        cs.store(group="budget", name=name, node=b)
    for lg in LOGGERS:
        cs.store(group="logger", name=lg, node=LoggerConfig(backends=[lg]))
    cs.store(group="logger", name="all", node=LoggerConfig(backends=list(LOGGERS)))
    cs.store(group="logger", name="none", node=LoggerConfig(backends=[]))
    for name, su in setups().items():
        cs.store(group="setup", name=name, package="_global_", node={"env": dict(su)})
    register_resolvers()
