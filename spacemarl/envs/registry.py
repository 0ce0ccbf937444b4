"""Env families, registered by their config dataclass: ``build_env(cfg, num_envs, ...)`` for any of them.

A family is a TorchRL ``EnvBase`` built as ``EnvClass(cfg, num_envs=, seed=, dtype=, device=)``
from its own config dataclass (the ``env`` config group's option). It exposes ``group_map``,
``metric_names``, ``steps_per_episode`` and ``get_rng_state``/``set_rng_state``, and emits
``episode_metrics`` [B, len(metric_names)] in ``next`` when an episode ends.
"""
from __future__ import annotations

from typing import Any, Callable

import torch

from spacemarl.errors import ConfigError

_FAMILIES: dict[str, tuple[type, Callable[..., Any]]] = {}


def register_env_family(name: str, config_cls: type, env_cls: Callable[..., Any]) -> None:
    """Register ``env_cls`` for configs of type ``config_cls`` under the family ``name``."""
    _FAMILIES[name] = (config_cls, env_cls)


def env_families() -> list[str]:
    return sorted(_FAMILIES)


def build_env(cfg: Any, num_envs: int, seed: int | None = 0, device: str | torch.device = "cpu",
              dtype: torch.dtype = torch.float32) -> Any:
    """The env of ``cfg``'s family with ``num_envs`` parallel worlds."""
    for name, (config_cls, env_cls) in _FAMILIES.items():
        if type(cfg) is config_cls:
            return env_cls(cfg.validate(), num_envs=num_envs, seed=seed, dtype=dtype, device=device)
    raise ConfigError(f"env config of type {type(cfg).__name__} belongs to no env family; registered: "
                      + ", ".join(f"{n} ({c.__name__})" for n, (c, _) in _FAMILIES.items()))


def config_from_dict(saved: dict) -> Any:
    """The env config a saved ``asdict`` came from: the family whose config has exactly these fields, else
    (a config saved before fields were added) the smallest family config that has every saved field."""
    from dataclasses import fields
    names = {name: {f.name for f in fields(c)} for name, (c, _) in _FAMILIES.items()}
    fits = sorted((len(ns - set(saved)), name) for name, ns in names.items() if ns >= set(saved))
    if fits:
        return _FAMILIES[fits[0][1]][0](**saved)
    raise ConfigError(f"a saved env config with fields {sorted(saved)} matches no env family; registered: "
                      + ", ".join(_FAMILIES))
