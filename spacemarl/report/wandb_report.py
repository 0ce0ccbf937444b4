"""A W&B report of a table's sweep: learning curves grouped by cell, and the table beside the thesis's values.

    # offline (no account): read the sweep's W&B run files, check them, write <sweep dir>/wandb_report.json
    python -m spacemarl.report.wandb_report multirun/table3_3/<date>
    # online, one command: upload the offline runs (wandb sync) and save the report in your W&B project
    python -m spacemarl.report.wandb_report multirun/table3_3/<date> --sync --save --entity <you>

The sweep must have logged to W&B (``logger.backends=[csv,wandb]``; offline by default, see
:class:`spacemarl.training.loggers.WandbLogger`), which gives every run the config keys ``sweep_dir``,
``cell`` and ``phase``. The report holds:

* one line plot per metric (``train/<metric>`` and ``eval/<metric>`` against ``frames``), the runs of
  this sweep (``config.sweep_dir``, ``config.phase = train``) grouped by ``config.cell``: the mean over
  seeds with a standard-deviation band;
* the table as :func:`spacemarl.report.write_report` prints it (ours, then the thesis's value, per
  cell), and the sweep's cells with their W&B run ids.

``--save`` needs ``pip install 'spacemarl[wandb]'`` (wandb-workspaces) and a W&B login.
"""
from __future__ import annotations

import argparse
import json
import struct
import subprocess
import sys
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from spacemarl.utils.io import atomic_write_json

# Curves of the report, when the runs logged them (SPEC 6 names; the table rows read these).
CURVE_METRICS = ("reward", "success_rate", "collisions_per_agent", "delta_v_per_agent_mps", "burns_per_agent",
                 "episode_fraction", "connectivity")
X_AXIS = "frames"
GROUP_KEY = "cell"

# The .wandb file: W&B's record log (a LevelDB-style log of protobuf ``Record`` messages).
_HEADER = struct.Struct("<4sHB")  # ident b":W&B", magic 0xBEE1, version 0
_RECORD = struct.Struct("<IHB")  # crc32 of type byte + payload, length, type
_BLOCK = 32768
_FULL, _FIRST, _MIDDLE, _LAST = 1, 2, 3, 4


class WandbFileError(ValueError):
    """A .wandb file this reader cannot read."""


def read_records(path: str | Path) -> Iterator[Any]:
    """The protobuf records (``wandb.proto.wandb_internal_pb2.Record``) of a run's ``.wandb`` file."""
    from wandb.proto import wandb_internal_pb2 as pb
    data = Path(path).read_bytes()
    if len(data) < _HEADER.size:
        raise WandbFileError(f"{path}: too short for a W&B run file")
    ident, magic, version = _HEADER.unpack_from(data, 0)
    if ident != b":W&B" or magic != 0xBEE1 or version != 0:
        raise WandbFileError(f"{path}: not a W&B run file (header {ident!r} {magic:#x} v{version})")
    pos, pending = _HEADER.size, b""
    while pos + _RECORD.size <= len(data):
        left = _BLOCK - pos % _BLOCK
        if left < _RECORD.size:  # block trailer
            pos += left
            continue
        crc, length, kind = _RECORD.unpack_from(data, pos)
        if kind == 0 and length == 0:  # zero padding to the end of the block
            pos += left
            continue
        payload = data[pos + _RECORD.size:pos + _RECORD.size + length]
        if len(payload) < length:
            break  # the run is still writing: the last record is partial
        if zlib.crc32(bytes([kind]) + payload) & 0xFFFFFFFF != crc:
            raise WandbFileError(f"{path}: bad checksum at byte {pos}")
        pos += _RECORD.size + length
        if kind == _FULL:
            chunk = payload
        elif kind == _FIRST:
            pending = payload
            continue
        elif kind == _MIDDLE:
            pending += payload
            continue
        elif kind == _LAST:
            chunk, pending = pending + payload, b""
        else:
            raise WandbFileError(f"{path}: unknown record type {kind} at byte {pos}")
        rec = pb.Record()
        rec.ParseFromString(chunk)
        yield rec


def _value(item: Any) -> Any:
    return json.loads(item.value_json) if item.value_json else None


def _key(item: Any) -> str:
    return item.key or "/".join(item.nested_key)


@dataclass
class WandbRun:
    """What the report needs of one W&B run, read from its local directory."""

    path: Path
    run_id: str = ""
    project: str = ""
    group: str = ""
    name: str = ""
    config: dict[str, Any] = field(default_factory=dict)
    history: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def cell(self) -> str:
        return str(self.config.get(GROUP_KEY, ""))


def read_run(run_dir: str | Path) -> WandbRun:
    """One run directory (``offline-run-*`` or ``run-*``, holding ``run-<id>.wandb``)."""
    run_dir = Path(run_dir)
    files = sorted(run_dir.glob("run-*.wandb"))
    if not files:
        raise WandbFileError(f"{run_dir}: no run-*.wandb file")
    run = WandbRun(path=run_dir)
    for rec in read_records(files[0]):
        kind = rec.WhichOneof("record_type")
        if kind == "run":
            r = rec.run
            run.run_id, run.project, run.group, run.name = r.run_id, r.project, r.run_group, r.display_name
            run.config.update({_key(u): _value(u) for u in r.config.update})
        elif kind == "config":
            run.config.update({_key(u): _value(u) for u in rec.config.update})
        elif kind == "history":
            run.history.append({_key(i): _value(i) for i in rec.history.item})
        elif kind == "summary":
            run.summary.update({_key(u): _value(u) for u in rec.summary.update})
    return run


def find_runs(sweep_dir: str | Path) -> list[WandbRun]:
    """The training runs (phase ``train``) of the sweep's cells, each cell's latest W&B run directory."""
    sweep_dir = Path(sweep_dir)
    runs = []
    for job in sorted({p.parent.parent for p in sweep_dir.glob("**/.hydra/overrides.yaml")}):
        if job == sweep_dir or "pretrain" in job.relative_to(sweep_dir).parts:
            continue
        dirs = sorted((job / "wandb").glob("*run-*"), key=lambda p: p.name)
        dirs = [d for d in dirs if d.is_dir() and list(d.glob("run-*.wandb"))]
        if dirs:
            runs.append(read_run(dirs[-1]))
    return runs


def _table_markdown(sweep_dir: Path) -> tuple[str, str]:
    """(table name, the report's table and notes as markdown: ours · thesis per cell)."""
    from spacemarl.report import write_report
    out = write_report(sweep_dir)
    md = out["markdown"].split("\n## Cells")[0].rstrip() + "\n"
    return out["table"], md


def report_spec(sweep_dir: str | Path, project: str | None = None) -> dict[str, Any]:
    """The report as data (what :func:`to_wandb_report` builds), checked against the sweep's run files.

    Raises ``ValueError`` naming what is missing: no W&B runs, runs without ``cell`` / ``sweep_dir``,
    or runs of another sweep.
    """
    sweep_dir = Path(sweep_dir).resolve()
    runs = find_runs(sweep_dir)
    if not runs:
        raise ValueError(f"no W&B runs under {sweep_dir}: run the sweep with logger.backends=[csv,wandb]")
    bad = [r.path for r in runs if not r.cell or "sweep_dir" not in r.config]
    if bad:
        raise ValueError(f"W&B runs without the config keys cell / sweep_dir (logged before they existed?): "
                         f"{', '.join(map(str, bad))}")
    sweep_key = str(runs[0].config["sweep_dir"])
    other = [r.path for r in runs if str(r.config["sweep_dir"]) != sweep_key]
    if other:
        raise ValueError(f"runs of another sweep dir than {sweep_key}: {', '.join(map(str, other))}")
    logged = set.intersection(*[{k for row in r.history for k in row} for r in runs])
    panels = [{"title": f"{prefix} {m}", "y": f"{prefix}/{m}"} for prefix in ("train", "eval")
              for m in CURVE_METRICS if f"{prefix}/{m}" in logged]
    if not panels or X_AXIS not in logged:
        raise ValueError(f"the runs logged none of the curves ({', '.join(CURVE_METRICS)}) against {X_AXIS}")
    table, md = _table_markdown(sweep_dir)
    cells: dict[str, list[str]] = {}
    for r in runs:
        cells.setdefault(r.cell, []).append(r.run_id)
    return {
        "title": f"{table}: {sweep_dir.name}",
        "description": f"spacemarl sweep {sweep_key}: learning curves by cell (mean ± std over seeds) and the table "
                       "beside the thesis's values",
        "project": project or runs[0].project,
        "group": runs[0].group,
        "filters": {"sweep_dir": sweep_key, "phase": "train"},
        "x": X_AXIS,
        "groupby": f"config.{GROUP_KEY}",
        "panels": panels,
        "table": table,
        "table_markdown": md,
        "cells": cells,
        "runs": {r.run_id: {"name": r.name, "cell": r.cell, "path": str(r.path), "steps": len(r.history)}
                 for r in runs},
    }


def to_wandb_report(spec: dict[str, Any], entity: str) -> Any:
    """The ``wandb_workspaces`` Report of ``spec`` (its runset: this sweep's training runs)."""
    try:
        import wandb_workspaces.reports.v2 as wr
    except ImportError as e:
        raise ImportError(f"building the W&B report needs wandb-workspaces ({e}): pip install 'spacemarl[wandb]'") from e
    f = spec["filters"]
    filters = f"Config('sweep_dir') = '{f['sweep_dir']}' and Config('phase') = '{f['phase']}'"
    runset = wr.Runset(entity=entity, project=spec["project"], name=spec["title"], filters=filters,
                       groupby=[spec["groupby"]])
    plots = [wr.LinePlot(title=p["title"], x=spec["x"], y=[p["y"]], groupby=spec["groupby"],
                         groupby_aggfunc="mean", groupby_rangefunc="stddev") for p in spec["panels"]]
    cells = "\n".join(f"| `{c}` | {', '.join(ids)} |" for c, ids in sorted(spec["cells"].items()))
    blocks = [wr.H1(text=spec["title"]), wr.P(text=spec["description"]),
              wr.PanelGrid(runsets=[runset], panels=plots),
              wr.H2(text="The table, ours beside the thesis"), wr.MarkdownBlock(text=spec["table_markdown"]),
              wr.H2(text="Cells"), wr.MarkdownBlock(text="| cell | W&B runs |\n|---|---|\n" + cells)]
    return wr.Report(entity=entity, project=spec["project"], title=spec["title"], description=spec["description"],
                     blocks=blocks, width="fluid")


def sync_runs(spec: dict[str, Any], entity: str | None) -> None:
    """``wandb sync`` the sweep's run directories into ``spec['project']``."""
    cmd = [sys.executable, "-m", "wandb", "sync", "--project", spec["project"]]
    if entity:
        cmd += ["--entity", entity]
    cmd += [r["path"] for r in spec["runs"].values()]
    subprocess.run(cmd, check=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m spacemarl.report.wandb_report", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sweep_dir", type=Path)
    ap.add_argument("--project", default=None, help="W&B project (default: the runs' own, logger.wandb_project)")
    ap.add_argument("--entity", default=None, help="W&B entity (user or team) for --sync / --save")
    ap.add_argument("--sync", action="store_true", help="upload the sweep's offline runs first (wandb sync)")
    ap.add_argument("--save", action="store_true", help="save the report in W&B and print its URL")
    args = ap.parse_args(argv)
    try:
        spec = report_spec(args.sweep_dir, args.project)
    except (ValueError, FileNotFoundError) as e:
        print(f"spacemarl.report.wandb_report: {e}", file=sys.stderr)
        return 2
    out = atomic_write_json(Path(args.sweep_dir) / "wandb_report.json", spec)
    print(f"{len(spec['runs'])} runs in {len(spec['cells'])} cells, {len(spec['panels'])} curves: {out}")
    if args.sync:
        sync_runs(spec, args.entity)
    if args.save:
        if not args.entity:
            print("spacemarl.report.wandb_report: --save needs --entity (your W&B user or team)", file=sys.stderr)
            return 2
        report = to_wandb_report(spec, args.entity)
        report.save()
        print(f"report: {report.url}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
