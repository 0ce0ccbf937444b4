"""Find the cells (jobs) of a sweep directory and their state: ok, failed, incomplete or missing.

A job directory is any folder under the sweep holding ``.hydra/overrides.yaml`` (Hydra writes it
when the job starts). Its state:

* ``ok``: ``summary.json`` exists and there is no ``error.txt``;
* ``failed``: ``error.txt`` exists (written by :class:`spacemarl.report.callback.ReportCallback`
  when the job raised);
* ``failed`` too: neither, but the callback recorded the job as completed (``status.json``);
* ``incomplete``: neither otherwise: the job is still running (a process holds its run lock,
  ``.running.lock``; :attr:`Job.running`), or was killed or interrupted;
* ``missing``: listed in the sweep manifest (``sweep_manifest.json``, every job the sweep or a
  later rerun into the same directory asked for) but no directory exists.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from spacemarl.utils.io import lock_holder

MANIFEST = "sweep_manifest.json"
ERROR_FILE = "error.txt"
STATUS_FILE = "status.json"
SUMMARY_FILE = "summary.json"
PREVIOUS_SUMMARY_FILE = "summary.previous.json"  # an earlier sitting's summary, set aside when a rerun starts
RUN_LOCK = ".running.lock"  # held by the process running the job (spacemarl.utils.io.hold_lock)
SEED_KEY = "seed"
# override keys (and their sub-keys) that do not identify a cell
NON_CELL_KEYS = ("experiment", "budget", "logger", "resume", "seeds", "methods", "threads", "device", "eval_episodes")


def override_map(overrides: list[str]) -> dict[str, str]:
    """["a=1", "+b=x", "~c"] -> {"a": "1", "b": "x"} (last wins, leading +/++ stripped)."""
    out: dict[str, str] = {}
    for o in overrides:
        if "=" not in o or o.startswith("~"):
            continue
        k, v = o.split("=", 1)
        out[k.lstrip("+")] = v
    return out


@dataclass
class Job:
    overrides: list[str]
    path: Path | None = None
    status: str = "missing"
    summary: dict | None = None
    error: str = ""
    config: dict = field(default_factory=dict)
    # the job's Hydra overrides (``hydra/launcher=submitit_slurm``, ``hydra.launcher.partition=...``):
    # a rerun command carries them, so that a cell of a cluster sweep is rerun on the cluster
    hydra_overrides: list[str] = field(default_factory=list)
    running: bool = False  # an incomplete job whose process is alive (holds the job's run lock)

    @property
    def values(self) -> dict[str, str]:
        return override_map(self.overrides)

    @property
    def seed(self) -> str:
        return self.values.get(SEED_KEY, str(self.config.get("seed", 0)))

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def load_json(self, name: str):
        if self.path is None or not (self.path / name).exists():
            return None
        with open(self.path / name) as f:
            return json.load(f)


def _read_job(path: Path) -> Job:
    with open(path / ".hydra" / "overrides.yaml") as f:
        overrides = [str(o) for o in (yaml.safe_load(f) or [])]
    job = Job(overrides=overrides, path=path)
    cfg_file = path / ".hydra" / "config.yaml"
    if cfg_file.exists():
        with open(cfg_file) as f:
            job.config = yaml.safe_load(f) or {}
    job.hydra_overrides = _hydra_overrides(path / ".hydra" / "hydra.yaml")
    if (path / ERROR_FILE).exists():
        job.status = "failed"
        job.error = (path / ERROR_FILE).read_text().strip()
    elif (path / SUMMARY_FILE).exists():
        try:
            with open(path / SUMMARY_FILE) as f:
                job.summary = json.load(f)
            job.status = "ok"
        except (OSError, json.JSONDecodeError) as e:
            job.status, job.error = "failed", f"summary.json unreadable: {e}"
    elif _recorded_status(path) == "completed":
        job.status = "failed"
        job.error = f"the job completed ({STATUS_FILE}) but left no summary.json"
    else:
        job.status = "incomplete"
        try:
            holder, lockable = lock_holder(path / RUN_LOCK), (path / RUN_LOCK).exists()
        except OSError:  # a filesystem without record locks
            holder, lockable = None, False
        job.running = holder is not None
        if holder:
            job.error = f"still running ({holder})"
        elif lockable:
            job.error = "killed or interrupted: no summary.json, no error.txt, and no process holds its run lock"
        else:  # started by a version without run locks, or on a filesystem without them
            job.error = "no summary.json and no error.txt: the job was interrupted, killed, or is still running"
    return job


def _recorded_status(path: Path) -> str | None:
    """The status the report callback last wrote for the job (running, failed, completed), if any."""
    try:
        with open(path / STATUS_FILE) as f:
            return json.load(f).get("status")
    except (OSError, json.JSONDecodeError, AttributeError):
        return None


def _hydra_overrides(hydra_yaml: Path) -> list[str]:
    """``hydra.overrides.hydra`` of a job's hydra.yaml or a sweep's multirun.yaml ([] when absent)."""
    if not hydra_yaml.exists():
        return []
    try:
        with open(hydra_yaml) as f:
            doc = yaml.safe_load(f) or {}
    except (OSError, yaml.YAMLError):
        return []
    return [str(o) for o in (((doc.get("hydra") or {}).get("overrides") or {}).get("hydra") or [])]


def cell_key(overrides: list[str], ignore: tuple[str, ...] = NON_CELL_KEYS) -> tuple:
    """The overrides that identify a cell: without ``ignore`` keys, their sub-keys and hydra.*."""
    def kept(k: str) -> bool:
        head = k.split(".", 1)[0]
        return k not in ignore and head not in ignore and head != "hydra"
    return tuple(sorted((k, v) for k, v in override_map(overrides).items() if kept(k)))


def read_manifest(sweep_dir: Path) -> dict:
    p = Path(sweep_dir) / MANIFEST
    if not p.exists():
        return {}
    with open(p) as f:
        return json.load(f)


def collect_jobs(sweep_dir: str | Path, ignore: tuple[str, ...] = NON_CELL_KEYS) -> list[Job]:
    """Every job of the sweep: those with a directory, plus manifest entries without one (missing).

    ``ignore``: override keys that do not identify a cell (budget, logger, resume, ...), used to
    match manifest entries to directories.
    """
    sweep_dir = Path(sweep_dir)
    found = [_read_job(p.parent.parent) for p in sorted(sweep_dir.glob("**/.hydra/overrides.yaml"))
             if p.parent.parent != sweep_dir and "pretrain" not in p.parent.parent.relative_to(sweep_dir).parts]
    sweep_hydra = _hydra_overrides(sweep_dir / "multirun.yaml")
    for j in found:
        if not j.hydra_overrides:  # a cell its launcher lost before it started: the sweep's launcher
            j.hydra_overrides = list(sweep_hydra)
    by_key = {cell_key(j.overrides, ignore): j for j in found}
    jobs = list(found)
    for overrides in read_manifest(sweep_dir).get("jobs", []):
        if cell_key(overrides, ignore) not in by_key:
            jobs.append(Job(overrides=list(overrides), status="missing", hydra_overrides=list(sweep_hydra),
                            error="listed by the sweep but never started (interrupted before it ran)"))
            by_key[cell_key(overrides, ignore)] = jobs[-1]
    return jobs
