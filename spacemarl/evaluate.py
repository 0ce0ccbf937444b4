"""Evaluate a saved policy: ``python -m spacemarl.evaluate checkpoint=PATH [n_agents=M] [episodes=100]
[n_obstacles=K] [seed=S] [render=episode.gif] [attention=fig.png [attention_agent=0]]``.

``checkpoint`` is a checkpoint file or a run directory holding one. ``attention``: thesis figure 4.2,
the attention of agent ``attention_agent`` at its first, middle and last decision of one evaluation
episode (world 0 of ``seed``), beside the entities' positions (:mod:`spacemarl.report.fig4_2`);
graph policies only.

The number of agents may differ from training (graph policies are size-independent, thesis
table 3.2); an MLP policy on global observations only fits its training size (clear error).
"""
from __future__ import annotations

import sys
from dataclasses import replace

import torch

from spacemarl.algorithms import algorithm_entry
from spacemarl.envs import EnvConfig, build_env
from spacemarl.errors import ConfigError
from spacemarl.training.checkpoint import load_checkpoint
from spacemarl.training.evaluation import evaluate, format_table, run_episodes

OPTIONS = {"checkpoint": str, "n_agents": int, "n_obstacles": int, "episodes": int, "seed": int, "render": str,
           "attention": str, "attention_agent": int}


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
    if "attention" in out:
        from spacemarl.report.fig4_2 import check_path
        check_path(out["attention"])
    elif "attention_agent" in out:
        raise ConfigError(f"attention_agent={out['attention_agent']} needs attention=FIGURE.png")
    return out


def checkpoint_env(path: str, changes: dict | None = None):
    """The env config a checkpoint was trained in (its own family), with ``changes`` applied, validated."""
    ck = load_checkpoint(path)
    from spacemarl.envs.registry import config_from_dict
    env_cfg = config_from_dict(ck["config"]["env"])  # the env family it was trained in
    return replace(env_cfg, **(changes or {})).validate()


def load_policy(path: str, env_cfg: EnvConfig):
    """The greedy policy of a checkpoint, checked against the env it will act in."""
    ck = load_checkpoint(path)
    cls, _ = algorithm_entry(ck["algorithm_name"])
    probe = build_env(env_cfg, num_envs=1, seed=0)
    return cls.policy_from_state({**ck["algorithm"], "seed": ck["config"]["seed"]}, probe), ck


def main(argv: list[str] | None = None) -> dict:
    try:
        args = parse_args(sys.argv[1:] if argv is None else argv)
        changes = {k: args[k] for k in ("n_agents", "n_obstacles") if k in args}
        env_cfg = checkpoint_env(args["checkpoint"], changes)
        policy, ck = load_policy(args["checkpoint"], env_cfg)
        if "attention" in args:
            from spacemarl.report.fig4_2 import graph_actor
            graph_actor(policy, args["checkpoint"])
            agent = args.get("attention_agent", 0)
            if not 0 <= agent < env_cfg.n_agents:
                raise ConfigError(f"attention_agent={agent} is not valid; choose one of 0..{env_cfg.n_agents - 1} "
                                  f"(the env has {env_cfg.n_agents} agents)")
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
    if "attention" in args:
        from spacemarl.report.fig4_2 import attention_figure
        print(f"attention: {attention_figure(policy, env_cfg, args['attention'], seed, args.get('attention_agent', 0))}")
    return summary


if __name__ == "__main__":
    with torch.no_grad():
        main()
