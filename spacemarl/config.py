"""Structured run configuration: the one source of truth for every setting.

Hydra YAML files under ``conf/`` only choose group options and override these defaults.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore

from spacemarl.envs.config import DYNAMICS, INFO_MODES, TASKS, EnvConfig
from spacemarl.errors import ConfigError, check_choice, check_range

ALGORITHMS = ("random", "spacemarl", "rmappo")  # built in; more register in spacemarl.algorithms
MODELS = ("graph", "mlp")
GRAPH_BACKENDS = ("dense", "pyg")
LOGGERS = ("csv", "wandb", "tensorboard")


@dataclass
class AlgorithmConfig:
    """Recurrent MAPPO hyperparameters (SPEC 5); ``name`` picks the learner."""

    name: str = "spacemarl"
    lr: float = 7e-4
    adam_eps: float = 1e-5
    ppo_epochs: int = 10
    num_minibatches: int = 1
    clip_epsilon: float = 0.2
    entropy_coeff: float = 0.01
    value_loss_coeff: float = 1.0
    huber_delta: float = 10.0
    clip_value: bool = True
    max_grad_norm: float = 10.0
    gamma: float = 0.99
    gae_lambda: float = 0.95
    chunk_length: int = 10
    # Whole episodes collected in every world per iteration (all worlds reset together); the
    # rollout is episodes_per_iteration x episode length steps and chunk_length must divide it.
    episodes_per_iteration: int = 2
    value_normalization: bool = True
    # Value-normaliser moments decay by beta per sample (beta**batch per update: MAPPO's ValueNorm
    # with per_element_update=True, what our measured runs use); false: beta per update (MAPPO's default).
    value_norm_per_element: bool = True
    normalize_advantage: bool = True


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


@dataclass
class BudgetConfig:
    """How long to train and how thoroughly to evaluate."""

    name: str = "quick"
    total_frames: int = 400_000  # env steps = world steps, summed over parallel worlds
    num_envs: int = 64
    eval_episodes: int = 100
    eval_every: int = 25  # iterations between evaluations
    checkpoint_every: int = 25  # iterations between checkpoints
    transfer_frames: int = 0  # ground pre-training before the space run (+experiment=transfer)
    seeds: int = 1  # seeds per cell of a table multirun (conf/experiment/table*.yaml), unless `seeds` is set


@dataclass
class LoggerConfig:
    backends: list[str] = field(default_factory=lambda: ["csv"])
    wandb_project: str = "spacemarl"
    wandb_mode: str = "auto"  # auto: online only when an account is configured, else offline
    progress_bar: bool = True


@dataclass
class RunConfig:
    env: EnvConfig = field(default_factory=EnvConfig)
    algorithm: AlgorithmConfig = field(default_factory=AlgorithmConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    budget: BudgetConfig = field(default_factory=BudgetConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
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
    # After training, also evaluate the policy with these team sizes (summary.json "eval_n_agents").
    eval_n_agents: list[int] = field(default_factory=list)
    # After training, also write per-agent / per-class metrics (summary.json "detail") and one row per
    # evaluation episode (eval_episodes.json).
    eval_detail: bool = False


def validate(cfg: RunConfig) -> RunConfig:
    """Cross-field checks that a single dataclass field cannot express."""
    cfg.env.validate()
    from spacemarl.algorithms import available
    check_choice("algorithm", cfg.algorithm.name, ["random", *available()])
    check_choice("model", cfg.model.name, MODELS)
    check_choice("model.graph_backend", cfg.model.graph_backend, GRAPH_BACKENDS)
    for b in cfg.logger.backends:
        check_choice("logger.backends[]", b, LOGGERS)
    check_choice("logger.wandb_mode", cfg.logger.wandb_mode, ("auto", "online", "offline", "disabled"))
    a = cfg.algorithm
    for key in ("lr", "clip_epsilon", "gamma", "gae_lambda"):
        check_range(f"algorithm.{key}", getattr(a, key), 0.0, 1.0, low_inclusive=False)
    for key in ("ppo_epochs", "num_minibatches", "chunk_length", "episodes_per_iteration"):
        check_range(f"algorithm.{key}", getattr(a, key), 1)
    check_range("budget.total_frames", cfg.budget.total_frames, 1)
    if cfg.pretrain_dynamics:
        check_choice("pretrain_dynamics", cfg.pretrain_dynamics, DYNAMICS)
        check_range("budget.transfer_frames", cfg.budget.transfer_frames, 1)
    check_range("budget.num_envs", cfg.budget.num_envs, 1)
    check_range("budget.eval_episodes", cfg.budget.eval_episodes, 1)
    check_range("budget.eval_every", cfg.budget.eval_every, 1)
    if a.name == "spacemarl" and cfg.model.name != "graph":
        raise ConfigError(f"algorithm=spacemarl needs model=graph, got model={cfg.model.name}; "
                          "use algorithm=rmappo for model=mlp")
    if cfg.model.name == "graph" and a.name != "random" and cfg.env.info_mode != "graph":
        raise ConfigError(f"model=graph needs info_mode=graph, got info_mode={cfg.env.info_mode}; "
                          "valid with model=mlp: local, global")
    if a.name == "rmappo" and cfg.model.name == "mlp" and cfg.env.info_mode == "graph":
        raise ConfigError("algorithm=rmappo model=mlp needs info_mode=local or info_mode=global, got graph")
    check_range("seeds", cfg.seeds, 0)
    for m in cfg.eval_n_agents:
        check_range("eval_n_agents[]", m, 1)
    if cfg.eval_n_agents and cfg.model.name == "mlp" and cfg.env.info_mode == "global" \
            and any(m != cfg.env.n_agents for m in cfg.eval_n_agents):
        raise ConfigError(f"eval_n_agents={list(cfg.eval_n_agents)} needs a policy that takes any team size "
                          "(model=graph or info_mode=local); info_mode=global observations grow with n_agents")
    steps = a.episodes_per_iteration * cfg.env.steps_per_episode
    if steps % a.chunk_length and cfg.model.recurrent and a.name != "random":
        raise ConfigError(f"algorithm.chunk_length={a.chunk_length} must divide the rollout of "
                          f"algorithm.episodes_per_iteration={a.episodes_per_iteration} x {cfg.env.steps_per_episode} "
                          f"steps = {steps}")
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
# sets the algorithm, the model, the information mode and the ground pre-training together.
METHODS = {
    "spacemarl": {"algorithm": "spacemarl", "model": "graph", "info_mode": "graph", "pretrain_dynamics": ""},
    "spacemarl_transfer": {"algorithm": "spacemarl", "model": "graph", "info_mode": "graph",
                           "pretrain_dynamics": "ground"},
    "rmappo_global": {"algorithm": "rmappo", "model": "mlp", "info_mode": "global", "pretrain_dynamics": ""},
    "rmappo_local": {"algorithm": "rmappo", "model": "mlp", "info_mode": "local", "pretrain_dynamics": ""},
    "random": {"algorithm": "random", "model": "graph", "info_mode": "graph", "pretrain_dynamics": ""},
}
# The teams of thesis Table 3.4 (task, agents, obstacles): `setup=<name>`.
SETUPS = {
    "rendezvous": {"task": "rendezvous", "n_agents": 3, "n_obstacles": 3},
    "cluster": {"task": "cluster", "n_agents": 4, "n_obstacles": 1},
    "trailing": {"task": "trailing", "n_agents": 3, "n_obstacles": 2},
}


def _seed_list(seeds, budget_seeds) -> str:
    """``${spacemarl_seeds:${seeds},${budget.seeds}}`` -> "0,1,...": the seed sweep of a table multirun."""
    n = int(seeds) or int(budget_seeds)
    if n < 1:
        raise ConfigError(f"seeds={seeds} (budget.seeds={budget_seeds}); valid: an integer >= 1")
    return ",".join(str(i) for i in range(n))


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


def register_configs() -> None:
    """Register the schema and every group option in Hydra's ConfigStore."""
    cs = ConfigStore.instance()
    cs.store(name="base", node=RunConfig)
    for d in DYNAMICS:
        cs.store(group="env", name=d, node={"dynamics": d}, package="env")
    for t in TASKS:
        cs.store(group="task", name=t, node={"task": t}, package="env")
    for m in INFO_MODES:
        cs.store(group="info_mode", name=m, node={"info_mode": m}, package="env")
    for a in ALGORITHMS:
        cs.store(group="algorithm", name=a, node=AlgorithmConfig(name=a))
    cs.store(group="model", name="graph", node=ModelConfig(name="graph"))
    cs.store(group="model", name="mlp", node=ModelConfig(name="mlp"))
    for name, b in BUDGETS.items():
        cs.store(group="budget", name=name, node=b)
    for lg in LOGGERS:
        cs.store(group="logger", name=lg, node=LoggerConfig(backends=[lg]))
    cs.store(group="logger", name="all", node=LoggerConfig(backends=list(LOGGERS)))
    cs.store(group="logger", name="none", node=LoggerConfig(backends=[]))
    for name, m in METHODS.items():
        cs.store(group="method", name=name, package="_global_",
                 node={"algorithm": {"name": m["algorithm"]}, "model": {"name": m["model"]},
                       "env": {"info_mode": m["info_mode"]}, "pretrain_dynamics": m["pretrain_dynamics"]})
    for name, su in SETUPS.items():
        cs.store(group="setup", name=name, package="_global_", node={"env": dict(su)})
    register_resolvers()
