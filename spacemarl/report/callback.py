"""Hydra callback of the table multiruns (``hydra.callbacks.report`` in conf/experiment/table3_base.yaml).

* ``on_multirun_start``: add every job of this sweep to ``sweep_manifest.json`` in the sweep
  directory (a union over the sweep and later reruns into it), so that cells that never started
  are reported as missing rather than dropped; and this sitting's command, commit and machine
  (:mod:`spacemarl.report.provenance`), which the report prints as its header.
* ``on_job_start`` / ``on_job_end`` (in the worker): the job holds its directory's run lock
  (``.running.lock``) from start to end, so that a report can tell a running cell from a killed one
  and a second process cannot run the same cell at once (it is refused, before it touches the
  directory); ``status.json`` in the job directory (at the start, an earlier sitting's
  ``summary.json`` moves to ``summary.previous.json``, so that a rerun that dies is reported
  incomplete, not with the old numbers); when the
  job raised, its traceback in ``error.txt``. With ``keep_going`` (default) the failure is then
  recorded as the job's result instead of being re-raised, so that the other cells and the report
  still run; the multirun exits with status 1 at the end when any of its own cells did not finish
  (another sitting's cells in the same directory are reported, but may still be running).
* ``on_multirun_end``: write the report (:func:`spacemarl.report.write_report`).
"""
from __future__ import annotations

import logging
import os
import socket
import sys
import time
import traceback
from pathlib import Path
from typing import IO, Any

from hydra.core.utils import JobReturn, JobStatus
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from spacemarl.report.collect import (ERROR_FILE, MANIFEST, PREVIOUS_SUMMARY_FILE, RUN_LOCK, STATUS_FILE, SUMMARY_FILE,
                                      cell_key, read_manifest)
from spacemarl.report.provenance import SITTINGS, sitting
from spacemarl.utils.io import atomic_write_json, atomic_write_text, file_lock, hold_lock, lock_holder

log = logging.getLogger(__name__)
MANIFEST_LOCK = f".{MANIFEST}.lock"  # in the sweep directory: held while the manifest is updated


def sweep_jobs(config: DictConfig) -> list[list[str]]:
    """The override lists of the jobs this multirun launches (as the basic sweeper expands them)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser
    params = config.hydra.sweeper.get("params")  # None, or a DictConfig (an empty one is falsy)
    params = OmegaConf.to_container(params, resolve=True) if params is not None else {}
    args = [f"{k}={v}" for k, v in params.items()] + list(config.hydra.overrides.task)
    batches = BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(args), None)
    return [list(job) for batch in batches for job in batch]


def add_to_manifest(sweep_dir: Path, experiment: str, jobs: list[list[str]], this_sitting: dict) -> None:
    """Add the jobs not yet listed and this sitting to the sweep's manifest. Under a lock: multiruns
    started into one directory at once (one per core, as the results page's sittings were) would
    otherwise each write back what it read, and all but one sitting would be lost."""
    with file_lock(sweep_dir / MANIFEST_LOCK):
        man = read_manifest(sweep_dir)
        known = [list(j) for j in man.get("jobs", [])]
        keyset = {cell_key(j) for j in known}
        known += [j for j in jobs if cell_key(j) not in keyset]
        sittings = list(man.get(SITTINGS, [])) + [this_sitting]
        atomic_write_json(sweep_dir / MANIFEST, {"experiment": experiment, "jobs": known, SITTINGS: sittings})


class ReportCallback(Callback):
    def __init__(self, keep_going: bool = True, report: bool = True, **_: Any) -> None:
        self.keep_going = keep_going
        self.report = report
        self._run_locks: dict[Path, IO] = {}  # job directory -> its held run lock (this process's jobs)

    def __getstate__(self) -> dict:  # sent to launcher workers before any job starts: no open files
        return {**self.__dict__, "_run_locks": {}}

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(str(config.hydra.sweep.dir))
        try:
            jobs = sweep_jobs(config)
        except Exception as e:  # noqa: BLE001 - a sweeper this code does not know: report found cells only
            log.warning("could not list the sweep's jobs (%s); the report will show the cells it finds", e)
            return
        add_to_manifest(sweep_dir, str(config.get("experiment", "")), jobs, sitting())

    def on_job_start(self, config: DictConfig, **kwargs: Any) -> None:
        out = Path(str(config.hydra.runtime.output_dir))
        owner = f"pid {os.getpid()} on {socket.gethostname()}, started {time.strftime('%Y-%m-%d %H:%M:%S %Z')}"
        try:
            lock = hold_lock(out / RUN_LOCK, owner)
        except OSError as e:
            log.warning("cannot lock %s (%s): on this filesystem a report cannot tell this cell running from killed, "
                        "and a second run of it is not refused", out / RUN_LOCK, e)
        else:
            if lock is None:
                raise RuntimeError(f"the cell {out} is already being run by "
                                   f"{lock_holder(out / RUN_LOCK) or 'another process'} (it holds {out / RUN_LOCK}); "
                                   "two runs of one cell would overwrite each other's checkpoints. Wait for it to "
                                   "end, or stop it and rerun with resume=true")
            self._run_locks[out] = lock
        (out / ERROR_FILE).unlink(missing_ok=True)
        if (out / SUMMARY_FILE).exists():  # an earlier sitting's result: a rerun that dies must not report it
            os.replace(out / SUMMARY_FILE, out / PREVIOUS_SUMMARY_FILE)
        atomic_write_json(out / STATUS_FILE, {"status": "running", "start": time.time()})

    def on_job_end(self, config: DictConfig, job_return: JobReturn, **kwargs: Any) -> None:
        out = Path(str(config.hydra.runtime.output_dir))
        if job_return.status == JobStatus.FAILED:
            err = job_return._return_value
            text = "".join(traceback.format_exception(type(err), err, err.__traceback__)) \
                if isinstance(err, BaseException) else repr(err)
            atomic_write_text(out / ERROR_FILE, text)
            atomic_write_json(out / STATUS_FILE, {"status": "failed", "end": time.time(), "error": repr(err)})
            log.error("cell %s failed: %r (see %s)", out.name, err, out / ERROR_FILE)
            if self.keep_going and str(config.hydra.get("mode")) == "RunMode.MULTIRUN":
                job_return.status = JobStatus.COMPLETED
                job_return._return_value = {"failed": True, "error": repr(err)}
        else:
            atomic_write_json(out / STATUS_FILE, {"status": "completed", "end": time.time()})
        lock = self._run_locks.pop(out, None)
        if lock is not None:
            lock.close()

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        if not self.report:
            return
        from spacemarl.report import write_report
        sweep_dir = Path(str(config.hydra.sweep.dir))
        out = write_report(sweep_dir)
        print(out["markdown"])
        print(f"report: {out['report']}", file=sys.stderr)
        try:  # this multirun's own cells decide its exit status; another sitting's may still be running
            own = {cell_key(j) for j in sweep_jobs(config)}
        except Exception:  # noqa: BLE001 - a sweeper this code does not know: every cell of the directory
            own = None
        mine = sum(own is None or k in own for k in out["failed_job_keys"])
        others = out["failed_jobs"] - mine
        if others:
            print(f"spacemarl: {others} cells of {sweep_dir} that this multirun did not run are not finished (another "
                  f"sitting may still be running them); see {out['report']}", file=sys.stderr)
        if mine:
            print(f"spacemarl: {mine} of {out['jobs'] if own is None else len(own)} cells did not finish; they are "
                  f"marked in {out['report']} with the commands that rerun them", file=sys.stderr)
            sys.exit(1)
