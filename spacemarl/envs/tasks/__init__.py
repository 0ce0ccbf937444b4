"""The task registry: a task is one file in this folder (a :class:`Task` subclass) plus one line below.

``register_task(MyTask)`` adds any other Task subclass (before ``spacemarl.config`` builds the Hydra
``task`` group, for it to appear there). Every list of tasks (``EnvConfig`` validation, the Hydra
``task`` and ``setup`` groups, ``spacemarl.envs.config.TASKS``) comes from this registry.
"""
from __future__ import annotations

from importlib import import_module

from spacemarl.envs.tasks.base import Episode, Step, Task
from spacemarl.errors import ConfigError

MATCHINGS = ("fixed", "hungarian")
_TASKS: dict[str, type[Task]] = {}


def register_task(task: type[Task]) -> type[Task]:
    """Register ``task`` under ``task.name`` (returns it, so it also works as a class decorator)."""
    if not (isinstance(task, type) and issubclass(task, Task)):
        raise ConfigError(f"register_task({task!r}): valid: a subclass of spacemarl.envs.tasks.Task")
    name = getattr(task, "name", "")
    if not name or not name.isidentifier():
        raise ConfigError(f"{task.__name__}.name={name!r} is not valid; valid: a Python identifier")
    if _TASKS.get(name, task) is not task:
        raise ConfigError(f"task {name!r} is already registered ({_TASKS[name].__qualname__}); choose another name")
    if not (isinstance(task.episode_length, int) and task.episode_length >= 1):
        raise ConfigError(f"{task.__name__}.episode_length={task.episode_length!r} is not valid; valid: an int >= 1")
    if task.matching not in MATCHINGS:
        raise ConfigError(f"{task.__name__}.matching={task.matching!r} is not valid; choose one of: "
                          + ", ".join(MATCHINGS))
    _TASKS[name] = task
    return task


def get_task(name: str) -> type[Task]:
    """The registered task ``name`` (ConfigError listing the registered ones otherwise)."""
    try:
        return _TASKS[name]
    except (KeyError, TypeError):
        raise ConfigError(f"env.task={name!r} is not valid; choose one of: {', '.join(_TASKS)}") from None


def task_names() -> tuple[str, ...]:
    """Registered task names, in registration order."""
    return tuple(_TASKS)


# The built-in tasks: one line each, naming the file whose ``TASK`` is registered.
BUILTIN_TASKS = (
    "rendezvous",
    "cluster",
    "trailing",
    "station_keeping",
)
for _file in BUILTIN_TASKS:
    register_task(import_module(f"{__name__}.{_file}").TASK)

__all__ = ["Task", "Step", "Episode", "register_task", "get_task", "task_names", "BUILTIN_TASKS"]
