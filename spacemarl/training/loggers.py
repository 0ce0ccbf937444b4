"""Metric loggers (csv, tensorboard, wandb), selectable and combinable; resume-safe."""
from __future__ import annotations

import csv
import io
import os
import secrets
from pathlib import Path
from typing import Any

from spacemarl.utils.io import atomic_write_text


class CSVLogger:
    """One row per logged step in ``metrics.csv``; columns grow as new keys appear."""

    def __init__(self, run_dir: Path, resume_step: int | None):
        self.path = run_dir / "metrics.csv"
        self.rows: list[dict[str, Any]] = []
        if self.path.exists() and resume_step is not None:
            with open(self.path, newline="") as f:
                self.rows = [r for r in csv.DictReader(f) if int(float(r["iteration"])) <= resume_step]
        self._flush()

    def log(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        self._flush()

    def _flush(self) -> None:
        keys: list[str] = []
        for r in self.rows:
            keys += [k for k in r if k not in keys]
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=keys or ["iteration"])
        w.writeheader()
        w.writerows(self.rows)
        atomic_write_text(self.path, buf.getvalue())

    def close(self) -> None:
        pass


class TensorBoardLogger:
    def __init__(self, run_dir: Path, resume_step: int | None):
        from torch.utils.tensorboard import SummaryWriter
        self.writer = SummaryWriter(str(run_dir / "tensorboard"), purge_step=None if resume_step is None
                                    else resume_step + 1)

    def log(self, row: dict[str, Any]) -> None:
        step = int(row["iteration"])
        for k, v in row.items():
            if k != "iteration" and isinstance(v, (int, float)):
                self.writer.add_scalar(k, v, step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


def sweep_cell(run_dir: Path) -> dict[str, str]:
    """W&B config keys that place a run in its table sweep (``spacemarl.report.wandb_report`` filters and
    groups by them): ``sweep_dir`` (absolute), ``cell`` (the job's overrides that name its cell, without
    the seed) and ``phase`` (``pretrain`` for the ground pre-training of a transfer run, else ``train``).
    Empty outside a Hydra multirun job."""
    try:
        from hydra.core.hydra_config import HydraConfig
        if not HydraConfig.initialized() or str(HydraConfig.get().mode) != "RunMode.MULTIRUN":
            return {}
        hc = HydraConfig.get()
    except Exception:  # noqa: BLE001 - not in Hydra
        return {}
    from spacemarl.report.collect import SEED_KEY, cell_key
    cell = ",".join(f"{k}={v}" for k, v in cell_key([str(o) for o in hc.overrides.task]) if k != SEED_KEY)
    return {"sweep_dir": str(Path(str(hc.sweep.dir)).resolve()), "cell": cell or "(default)",
            "phase": "pretrain" if run_dir.name == "pretrain" else "train"}


class WandbLogger:
    """W&B: offline unless an account is configured (or ``logger.wandb_mode=online``).

    The run is named after its job directory and its config carries :func:`sweep_cell`'s keys.
    """

    def __init__(self, run_dir: Path, resume_step: int | None, config: dict, project: str, group: str, mode: str):
        import wandb
        if mode == "auto":
            has_key = bool(os.environ.get("WANDB_API_KEY")) or (Path.home() / ".netrc").exists() and \
                "api.wandb.ai" in (Path.home() / ".netrc").read_text()
            mode = os.environ.get("WANDB_MODE", "online" if has_key else "offline")
        id_file = run_dir / "wandb_id.txt"
        run_id = id_file.read_text().strip() if id_file.exists() else secrets.token_hex(6)
        atomic_write_text(id_file, run_id)
        self.resume_step = resume_step
        meta = sweep_cell(run_dir)
        name = f"{run_dir.parent.name}/pretrain" if meta.get("phase") == "pretrain" else run_dir.name
        self.run = wandb.init(project=project, group=group, config={**config, **meta}, dir=str(run_dir), mode=mode,
                              id=run_id, resume="allow", reinit="finish_previous", name=name if meta else None)

    def log(self, row: dict[str, Any]) -> None:
        self.run.log({k: v for k, v in row.items() if isinstance(v, (int, float))}, step=int(row["iteration"]))

    def close(self) -> None:
        self.run.finish()


class MultiLogger:
    def __init__(self, loggers: list):
        self.loggers = loggers

    def log(self, row: dict[str, Any]) -> None:
        for lg in self.loggers:
            lg.log(row)

    def close(self) -> None:
        for lg in self.loggers:
            lg.close()


def make_logger(backends: list[str], run_dir: Path, resume_step: int | None, config: dict, project: str,
                group: str, wandb_mode: str) -> MultiLogger:
    out = []
    for b in backends:
        if b == "csv":
            out.append(CSVLogger(run_dir, resume_step))
        elif b == "tensorboard":
            out.append(TensorBoardLogger(run_dir, resume_step))
        elif b == "wandb":
            out.append(WandbLogger(run_dir, resume_step, config, project, group, wandb_mode))
    return MultiLogger(out)
