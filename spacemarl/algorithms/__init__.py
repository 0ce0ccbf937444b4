"""Learners, registered by name: adding one is one module here plus one ``conf/algorithm/<name>.yaml``.

A learner module defines a config dataclass (subclass of :class:`AlgorithmConfig`, holding
every hyperparameter with its default) and an :class:`Algorithm` subclass, and registers them:

    @register_algorithm("vdn", VDNConfig)
    class VDN(Algorithm): ...

The experiment loop (:class:`spacemarl.training.experiment.Experiment`) does the rest:
collection, evaluation, checkpoints, logging and resume. Several names may share one class
(presets: ``spacemarl`` and ``rmappo`` are MAPPO). Modules here are imported on first use.
"""
from __future__ import annotations

import importlib
import pkgutil
from typing import Callable

from spacemarl.algorithms.base import Algorithm, AlgorithmConfig
from spacemarl.errors import ConfigError

_REGISTRY: dict[str, tuple[type[Algorithm], type[AlgorithmConfig]]] = {}


def register_algorithm(name: str, config: type[AlgorithmConfig]) -> Callable[[type], type]:
    """Register ``cls`` under ``name`` with its config dataclass ``config``."""
    def deco(cls: type) -> type:
        if name in _REGISTRY and _REGISTRY[name][0] is not cls:
            raise ValueError(f"algorithm {name!r} is registered twice ({_REGISTRY[name][0].__name__}, {cls.__name__})")
        _REGISTRY[name] = (cls, config)
        return cls
    return deco


def _load_all() -> None:
    for mod in pkgutil.iter_modules(__path__):
        if mod.name != "base":
            importlib.import_module(f"{__name__}.{mod.name}")


def available() -> list[str]:
    _load_all()
    return sorted(_REGISTRY)


def algorithm_entry(name: str) -> tuple[type[Algorithm], type[AlgorithmConfig]]:
    """(class, config class) registered under ``name``; a clear error naming the valid ones otherwise."""
    _load_all()
    if name not in _REGISTRY:
        raise ConfigError(f"algorithm={name!r} is not registered; valid: {', '.join(available())}")
    return _REGISTRY[name]


def config_classes() -> dict[str, type[AlgorithmConfig]]:
    """Every registered config dataclass by its class name (Hydra schemas ``algorithm/<ClassName>``)."""
    _load_all()
    return {c.__name__: c for _, c in _REGISTRY.values()}


__all__ = ["Algorithm", "AlgorithmConfig", "register_algorithm", "available", "algorithm_entry", "config_classes"]
