"""Learners, registered by name: adding one needs one module here and one config.

A learner module defines a class with ``__init__(self, cfg: RunConfig)`` and
``run(self) -> tuple[dict, int]`` (final evaluation summary, frames used), decorated with
``@register_algorithm("name")``. Modules in this package are imported on first use.
"""
from __future__ import annotations

import importlib
import pkgutil
from typing import Callable

from spacemarl.errors import ConfigError

_REGISTRY: dict[str, type] = {}


def register_algorithm(name: str) -> Callable[[type], type]:
    def deco(cls: type) -> type:
        _REGISTRY[name] = cls
        return cls
    return deco


def _load_all() -> None:
    for mod in pkgutil.iter_modules(__path__):
        importlib.import_module(f"{__name__}.{mod.name}")


def available() -> list[str]:
    _load_all()
    return sorted(_REGISTRY)


def run_algorithm(cfg) -> tuple[dict, int]:
    _load_all()
    if cfg.algorithm.name not in _REGISTRY:
        raise ConfigError(f"algorithm={cfg.algorithm.name!r} is not registered; valid: {', '.join(available())}")
    return _REGISTRY[cfg.algorithm.name](cfg).run()
