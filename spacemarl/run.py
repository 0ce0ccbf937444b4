"""Hydra entry point: ``python -m spacemarl.run [group=option ...] [key=value ...]``."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from spacemarl.config import RunConfig, register_configs, validate
from spacemarl.errors import ConfigError



CONF_DIR = str(Path(__file__).resolve().parent / "conf")  # inside the package: installed wheels carry it


def register_launchers() -> None:
    """spacemarl's launchers (hydra_plugins.spacemarl_launchers) in Hydra's plugin registry.

    Hydra finds them by scanning the ``hydra_plugins`` namespace in an installed wheel, but not in
    every editable install; registering them here makes ``hydra/launcher=...`` work in both. The
    launcher configs of conf/hydra/launcher/ replace the plugins' configs of the same name (which
    Hydra would otherwise merge in as schemas, with a deprecation warning).
    """
    from hydra.core.config_store import ConfigStore
    from hydra.core.plugins import Plugins
    from hydra_plugins.spacemarl_launchers import LAUNCHERS
    plugins = Plugins.instance()  # the scan that imports the plugins (and so their configs) happens here
    for cls in LAUNCHERS:
        plugins.register(cls)
    group = ConfigStore.instance().repo.get("hydra", {}).get("launcher", {})
    for f in (Path(CONF_DIR) / "hydra" / "launcher").glob("*.yaml"):
        group.pop(f.name, None)


register_configs()
register_launchers()


def dispatch(cfg: RunConfig) -> dict:
    """Run what ``cfg.entry`` names and return its summary."""
    if cfg.entry.startswith("game."):
        from spacemarl.game import experiments
        name = cfg.entry.split(".", 1)[1]
        from spacemarl.report import run_report
        fn = experiments.EXPERIMENTS.get(name) if name in run_report.GAME_TABLES else None
        if fn is None:
            valid = [f"game.{k}" for k in experiments.EXPERIMENTS if k in run_report.GAME_TABLES]
            raise ConfigError(f"entry={cfg.entry!r} is not a game experiment; valid: {', '.join(valid)}")
        start = time.perf_counter()
        print(fn(Path(cfg.run_dir)))
        print(f"report: {run_report.write(cfg.run_dir, name, time.perf_counter() - start)}")
        return {}
    if cfg.entry == "report.table3_1":
        from spacemarl.report import table3_1
        print(table3_1.write(Path(cfg.run_dir)))
        return {}
    if cfg.entry not in ("train", "fig4_2"):
        raise ConfigError(f"entry={cfg.entry!r} is not valid; choose train, fig4_2, report.table3_1 or game.<table>")
    from spacemarl.report.provenance import sitting
    from spacemarl.training.train import train
    start, started = time.perf_counter(), sitting() if cfg.entry == "fig4_2" else None
    summary = train(cfg)
    if cfg.entry == "fig4_2":  # +experiment=fig4_2: train, then draw the figure from the run's checkpoint
        from spacemarl.report import fig4_2, run_report
        summary["figure"] = fig4_2.write(Path(cfg.run_dir))
        print(f"figure: {summary['figure']}")
        print(f"report: {run_report.write(cfg.run_dir, 'fig4_2', time.perf_counter() - start, started=started)}")
    return summary


def run(cfg: DictConfig) -> dict:
    """Resolve, validate and run; a bad setting exits with one clear message (status 2)."""
    try:
        obj: RunConfig = OmegaConf.to_object(cfg)
        if obj.run_dir == ".":
            from hydra.core.hydra_config import HydraConfig
            obj.run_dir = HydraConfig.get().runtime.output_dir if HydraConfig.initialized() else "."
        validate(obj)
        return dispatch(obj)
    except ConfigError as e:
        print(f"spacemarl: configuration error: {e}", file=sys.stderr)
        if _in_multirun():  # a failed cell of a sweep, recorded by its callback; the other cells go on
            raise
        sys.exit(2)


def _in_multirun() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode
    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


@hydra.main(config_path=CONF_DIR, config_name="config", version_base="1.3")
def _hydra_main(cfg: DictConfig) -> None:
    run(cfg)


def without_task_for_taskless_env(argv: list[str]) -> list[str]:
    """``argv`` plus ``~task`` when it picks an env family without tasks (``env=rover_tower``) and says
    nothing about the task: the default ``task: rendezvous`` belongs to the satellite families only."""
    from spacemarl.config import TASKLESS_ENVS
    at = [i for i, a in enumerate(argv) if a.startswith("env=") and a.split("=", 1)[1] in TASKLESS_ENVS]
    if not at or any(a.lstrip("+~").startswith("task") for a in argv):
        return argv
    return [*argv[:at[-1] + 1], "~task", *argv[at[-1] + 1:]]  # beside it: Hydra's flags may follow


def main() -> None:
    """``python -m spacemarl.run [overrides]``: Hydra's entry point."""
    sys.argv = [sys.argv[0], *without_task_for_taskless_env(sys.argv[1:])]
    _hydra_main()


if __name__ == "__main__":
    main()
