"""Evaluate a saved policy: ``python -m spacemarl.evaluate checkpoint=PATH [n_agents=M] [episodes=100]
[n_obstacles=K] [seed=S] [render=episode.gif]``.

The number of agents may differ from training (graph policies are size-independent, thesis
table 3.2); an MLP policy on global observations only fits its training size (clear error).
"""
from __future__ import annotations

import sys
from dataclasses import fields, replace

import torch

from spacemarl.algorithms import algorithm_entry
from spacemarl.envs import EnvConfig, build_env
from spacemarl.errors import ConfigError
from spacemarl.training.checkpoint import load_checkpoint
from spacemarl.training.evaluation import evaluate, format_table, run_episodes

OPTIONS = {"checkpoint": str, "n_agents": int, "n_obstacles": int, "episodes": int, "seed": int, "render": str}


def parse_args(argv: list[str]) -> dict:
    out: dict = {}
    for arg in argv:
        key, sep, value = arg.partition("=")
        if not sep or key not in OPTIONS:
            raise ConfigError(f"argument {arg!r} is not valid; use key=value with key in: {', '.join(OPTIONS)}")
        try:
            out[key] = OPTIONS[key](value)
        except ValueError:
            raise ConfigError(f"{key}={value!r} is not a valid {OPTIONS[key].__name__}") from None
    if "checkpoint" not in out:
        raise ConfigError("checkpoint=PATH is required")
    return out


def load_policy(path: str, env_cfg: EnvConfig):
    """The greedy policy of a checkpoint, checked against the env it will act in."""
    ck = load_checkpoint(path)
    cls, _ = algorithm_entry(ck["algorithm_name"])
    probe = build_env(env_cfg, num_envs=1, seed=0)
    return cls.policy_from_state({**ck["algorithm"], "seed": ck["config"]["seed"]}, probe), ck


def main(argv: list[str] | None = None) -> dict:
    try:
        args = parse_args(sys.argv[1:] if argv is None else argv)
        ck = load_checkpoint(args["checkpoint"])
        saved = ck["config"]["env"]
        from spacemarl.envs import AsyncEnvConfig
        config_cls = AsyncEnvConfig if "mu_max" in saved else EnvConfig  # the env family it was trained in
        names = {f.name for f in fields(config_cls)}
        env_cfg = config_cls(**{k: v for k, v in saved.items() if k in names})
        changes = {k: args[k] for k in ("n_agents", "n_obstacles") if k in args}
        env_cfg = replace(env_cfg, **changes).validate()
        policy, ck = load_policy(args["checkpoint"], env_cfg)
    except ConfigError as e:
        print(f"spacemarl.evaluate: {e}", file=sys.stderr)
        sys.exit(2)
    seed = args.get("seed", ck["config"]["eval_seed"])
    summary = evaluate(policy, env_cfg, args.get("episodes", 100), seed)
    env = build_env(env_cfg, num_envs=1, seed=seed)
    print(format_table(summary, env.metric_names,
                       title=f"{args['checkpoint']} on N={env_cfg.n_agents}, M={env_cfg.n_obstacles}"))
    if "render" in args:
        run_episodes(policy, env)
        print(f"rendered: {env.render_episode(args['render'])}")
    return summary


if __name__ == "__main__":
    with torch.no_grad():
        main()
