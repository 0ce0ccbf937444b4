"""spacemarl's Hydra launchers: Slurm job arrays and local processes (submitit) and Ray.

Chosen with ``hydra/launcher=<name>`` (configs in ``spacemarl/conf/hydra/launcher/``):

* ``submitit_slurm`` / ``submitit_local``: the hydra-submitit-launcher's worker (``pip install
  'spacemarl[slurm]'``); the cells of a sweep are one Slurm job array;
* ``ray``: the hydra-ray-launcher's worker (``pip install 'spacemarl[ray]'``) on a local Ray
  (``hydra.launcher.ray.init.address=null``) or an existing cluster (its address).

What they add to the plugins': a cell whose worker dies outside Python (Slurm timeout, out of
memory, node failure, cancelled, a Ray worker killed) does not take the sweep down. Its job directory
gets ``error.txt`` and ``status.json`` as for a cell that raised (see
:mod:`spacemarl.report.callback`), the other cells' results are kept, and the report marks it FAILED
with the command that reruns it. The plugins themselves are imported only when a launcher is made,
so that Hydra's plugin scan works without them and a missing extra is one clear error.

The classes live in the ``hydra_plugins`` namespace because Hydra instantiates launchers only from
there; ``spacemarl.run`` also registers them explicitly, which an editable install needs.
"""
from __future__ import annotations

import importlib
import json
import logging
import os
import time
from pathlib import Path
from typing import Any, Sequence

from hydra.core.hydra_config import HydraConfig
from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, filter_overrides, setup_globals
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict

log = logging.getLogger(__name__)

# ray.init arguments that start a local Ray and that Ray refuses when joining an existing cluster
RAY_LOCAL_ONLY = ("num_cpus", "num_gpus", "resources", "object_store_memory", "include_dashboard",
                  "dashboard_host", "dashboard_port", "_node_ip_address", "_temp_dir", "_system_config")


def require(module: str, launcher: str, extra: str) -> Any:
    """Import ``module`` or say which extra brings it."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise ImportError(f"hydra/launcher={launcher} needs the {extra!r} extra ({e}); install it with: "
                          f"pip install 'spacemarl[{extra}]'") from e


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class _Base(Launcher):
    """Shared by the launchers: set-up, per-job configs and failures recorded as cell results."""

    name = "?"

    def __init__(self) -> None:
        self.config: DictConfig | None = None
        self.hydra_context: HydraContext | None = None
        self.task_function: TaskFunction | None = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.config, self.hydra_context, self.task_function = config, hydra_context, task_function

    def _sweep_dir(self) -> Path:
        assert self.config is not None
        d = Path(str(self.config.hydra.sweep.dir))
        d.mkdir(parents=True, exist_ok=True)
        if "mode" in self.config.hydra.sweep and self.config.hydra.sweep.mode is not None:
            os.chmod(d, mode=int(str(self.config.hydra.sweep.mode), 8))
        return d

    def _log_jobs(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> None:
        log.info("%s launcher: %d jobs, sweep output dir: %s", self.name, len(job_overrides),
                 self.config.hydra.sweep.dir if self.config is not None else "?")
        for i, ov in enumerate(job_overrides):
            log.info("\t#%d : %s", initial_job_idx + i, " ".join(filter_overrides(ov)))

    def job_dir(self, overrides: Sequence[str]) -> Path | None:
        """The output directory of the job with ``overrides`` (as ``run_job`` computes it)."""
        assert self.hydra_context is not None and self.config is not None
        previous = HydraConfig.instance().cfg
        try:
            cfg = self.hydra_context.config_loader.load_sweep_config(self.config, list(overrides))
            HydraConfig.instance().set_config(cfg)
            return Path(str(cfg.hydra.sweep.dir)) / str(cfg.hydra.sweep.subdir)
        except Exception as e:  # noqa: BLE001 - no directory to record the failure in: logged only
            log.error("could not work out the directory of job %s: %r", list(overrides), e)
            return None
        finally:
            if previous is not None:
                HydraConfig.instance().set_config(previous)

    def _keep_going(self) -> bool:
        assert self.config is not None
        report = (self.config.hydra.get("callbacks") or {}).get("report")
        return bool(report is not None and report.get("keep_going", True))

    def failed(self, overrides: Sequence[str], error: BaseException | str, detail: str = "") -> JobReturn:
        """The result of a job whose worker died: recorded in its job directory like a cell that raised.

        With the report callback's ``keep_going`` the sweep goes on (the job counts as completed with
        ``{"failed": True}``, as the callback does for a cell that raised); otherwise it fails.
        """
        text = f"{type(error).__name__ if isinstance(error, BaseException) else 'Error'}: {error}"
        if detail:
            text += "\n\n" + detail.strip()
        text = (f"the {self.name} launcher lost this cell (its worker died outside Python: timeout, out of memory, "
                f"node failure or cancelled)\n" + text)
        out = self.job_dir(overrides)
        if out is not None:
            if not (out / "summary.json").exists():
                if not (out / ".hydra" / "overrides.yaml").exists():  # never started: make it a cell the report sees
                    _atomic_write(out / ".hydra" / "overrides.yaml", OmegaConf.to_yaml(OmegaConf.create(list(overrides))))
                _atomic_write(out / "error.txt", text + "\n")
                _atomic_write(out / "status.json", json.dumps({"status": "failed", "end": time.time(),
                                                               "error": text.splitlines()[-1]}) + "\n")
            log.error("cell %s failed in the %s launcher: %s (see %s)", out.name, self.name, error, out / "error.txt")
        ret = JobReturn(overrides=list(overrides))
        if self._keep_going():
            ret.status = JobStatus.COMPLETED
            ret._return_value = {"failed": True, "error": text.splitlines()[-1]}
        else:
            ret.status = JobStatus.FAILED
            ret._return_value = error if isinstance(error, BaseException) else RuntimeError(text)
        return ret


class _Submitit(_Base):
    """submitit executors (``executor`` = "slurm" or "local"), parameters as hydra-submitit-launcher's."""

    executor = "?"

    def __init__(self, **params: Any) -> None:
        super().__init__()
        mod = require("hydra_plugins.hydra_submitit_launcher.submitit_launcher", self.name, "slurm")
        self._worker_cls = mod.SlurmLauncher if self.executor == "slurm" else mod.LocalLauncher
        self.params = {k: OmegaConf.to_container(v, resolve=True) if OmegaConf.is_config(v) else v
                       for k, v in params.items()}
        self.worker = self._worker_cls(**self.params)  # the plugin's launcher: its __call__ runs one job

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        super().setup(hydra_context=hydra_context, task_function=task_function, config=config)
        self.worker.setup(hydra_context=hydra_context, task_function=task_function, config=config)

    def make_executor(self) -> Any:
        """The submitit executor with this launcher's parameters (what hydra-submitit-launcher builds)."""
        submitit = require("submitit", self.name, "slurm")
        from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf
        init_keys = {"submitit_folder", "max_num_timeout"}
        init = {"folder": self.params["submitit_folder"]}
        if "max_num_timeout" in self.params:
            init[f"{self.executor}_max_num_timeout"] = self.params["max_num_timeout"]
        executor = submitit.AutoExecutor(cluster=self.executor, **init)
        base = set(OmegaConf.structured(BaseQueueConf).keys())
        executor.update_parameters(**{k if k in base else f"{self.executor}_{k}": v
                                      for k, v in self.params.items() if k not in init_keys})
        return executor

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        assert self.config is not None and len(job_overrides) > 0
        self._log_jobs(job_overrides, initial_job_idx)
        self._sweep_dir()
        executor = self.make_executor()
        args = [(list(ov), "hydra.sweep.dir", initial_job_idx + i, f"job_id_for_{initial_job_idx + i}",
                 Singleton.get_state()) for i, ov in enumerate(job_overrides)]
        jobs = executor.map_array(self.worker, *zip(*args))
        out: list[JobReturn] = []
        for job, ov in zip(jobs, job_overrides):
            try:
                out.append(job.results()[0])
            except Exception as e:  # noqa: BLE001 - submitit's UncompletedJobError / FailedJobError and the like
                detail = ""
                try:
                    detail = f"submitit job {job.job_id}; its log: {job.paths.stderr}\n" + (job.stderr() or "")[-4000:]
                except Exception:  # noqa: BLE001 - no log to quote
                    pass
                out.append(self.failed(ov, e, detail))
        return out


class SubmititSlurmLauncher(_Submitit):
    """The cells as one Slurm job array (``sbatch --array=0-<n-1>%<array_parallelism>``)."""

    name = "submitit_slurm"
    executor = "slurm"


class SubmititLocalLauncher(_Submitit):
    """The cells as local processes (submitit's local executor): a Slurm sweep's rehearsal on one machine."""

    name = "submitit_local"
    executor = "local"


class RayLauncher(_Base):
    """The cells as Ray tasks on a local Ray (``ray.init.address: null``) or an existing cluster.

    ``ray.init``: keyword arguments of ``ray.init``; null values are left out, and so are those that
    only concern starting a local Ray (num_cpus, include_dashboard, ...) when an address is given.
    ``ray.remote``: resources of each cell's task (``num_cpus``, ``num_gpus``, ``max_retries``, ...).
    """

    name = "ray"

    def __init__(self, ray: DictConfig | dict) -> None:
        super().__init__()
        require("hydra_plugins.hydra_ray_launcher._launcher_util", self.name, "ray")
        cfg = OmegaConf.to_container(ray, resolve=True) if OmegaConf.is_config(ray) else dict(ray)
        self.init_args: dict[str, Any] = dict(cfg.get("init") or {})
        self.remote_args: dict[str, Any] = dict(cfg.get("remote") or {})

    def ray_init_kwargs(self) -> dict[str, Any]:
        """The arguments given to ``ray.init``."""
        kw = {k: v for k, v in self.init_args.items() if v is not None}
        if kw.get("address"):
            dropped = [k for k in kw if k in RAY_LOCAL_ONLY]
            if dropped:
                log.info("joining the Ray cluster at %s: ignoring %s (they only concern a local Ray)",
                         kw["address"], ", ".join(dropped))
            kw = {k: v for k, v in kw.items() if k not in RAY_LOCAL_ONLY}
        else:
            kw.pop("address", None)
        return kw

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        import ray
        from hydra_plugins.hydra_ray_launcher._launcher_util import launch_job_on_ray
        assert self.config is not None and self.hydra_context is not None and self.task_function is not None
        setup_globals()
        self._log_jobs(job_overrides, initial_job_idx)
        self._sweep_dir()
        if not ray.is_initialized():
            kw = self.ray_init_kwargs()
            # no usage report from a Ray this launcher starts (RAY_USAGE_STATS_ENABLED=1 turns it back on)
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
            log.info("ray.init(%s)", ", ".join(f"{k}={v!r}" for k, v in kw.items()))
            ray.init(**kw)
        runs = []
        for i, ov in enumerate(job_overrides):
            idx = initial_job_idx + i
            sweep_config = self.hydra_context.config_loader.load_sweep_config(self.config, list(ov))
            with open_dict(sweep_config):
                sweep_config.hydra.job.id = f"job_id_for_{idx}"
                sweep_config.hydra.job.num = idx
            runs.append(launch_job_on_ray(self.hydra_context, OmegaConf.create(self.remote_args), sweep_config,
                                          self.task_function, Singleton.get_state()))
        out: list[JobReturn] = []
        for run, ov in zip(runs, job_overrides):
            try:
                out.append(ray.get(run))
            except Exception as e:  # noqa: BLE001 - RayTaskError, WorkerCrashedError, OutOfMemoryError, ...
                out.append(self.failed(ov, e))
        return out


LAUNCHERS: tuple[type[Launcher], ...] = (SubmititSlurmLauncher, SubmititLocalLauncher, RayLauncher)

__all__ = ["SubmititSlurmLauncher", "SubmititLocalLauncher", "RayLauncher", "LAUNCHERS", "require"]
