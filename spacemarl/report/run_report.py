"""Reports of the single-run experiments: the chapter-5 game tables (``+experiment=table5_3 | table5_6 |
table5_8 | fig5_1``) and Figure 4.2 (``+experiment=fig4_2``, one training run and its attention figure).
Each experiment writes its own table (``<name>.md`` / ``.csv`` / ``.png``) into its run directory; this
puts them behind the provenance header of the training tables (the command, the commit, the machine,
the wall time) as ``report.md``, ``report.csv`` and ``report.png``, so that ``python -m spacemarl.report
<run_dir> --publish docs/results`` publishes them as it does the training tables (issue 17).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from spacemarl.report.provenance import format_hours, sitting
from spacemarl.utils.io import atomic_write

RUN_REPORTS = {"fig4_2": "Figure 4.2: the graph transformer's attention at three decision times",
               "table5_3": "Table 5.3: one-shot game, the mixed equilibrium against F/G",
               "table5_6": "Tables 5.6-5.7: EKF tracking by the Haystack radar",
               "table5_8": "Table 5.8: repeated game, the recommended strategies",
               "fig5_1": "Figure 5.1: the one-shot equilibrium over G, H and theta"}
GAME_TABLES = ("table5_3", "table5_6", "table5_8", "fig5_1")  # the chapter-5 ones (no training)
MARKER = "run_report.json"  # names the experiment of a run directory
OLD_MARKER = "game_report.json"  # its name before fig4_2 had a report (run directories of earlier commits)


def _write(path: Path, data: bytes) -> None:
    atomic_write(path, lambda tmp: Path(tmp).write_bytes(data), suffix=path.suffix)


def write(run_dir: str | Path, name: str, wall_s: float, argv: list[str] | None = None,
          started: dict | None = None) -> Path:
    """Wrap the outputs ``name`` wrote into ``run_dir`` as report.md / .csv / .png with the provenance
    header of this process (``argv``: its command line; ``started``: its :func:`sitting` taken when the
    experiment began, so that a long run names the commit it started on); returns report.md's path."""
    if name not in RUN_REPORTS:
        raise ValueError(f"{name!r} is not a single-run experiment; valid: {', '.join(RUN_REPORTS)}")
    run_dir = Path(run_dir)
    s = dict(started) if started is not None else sitting(argv)
    if started is None:
        s["started"] = time.strftime("%Y-%m-%d %H:%M:%S %Z", time.localtime(time.time() - wall_s))
    header = [f"# {RUN_REPORTS[name]}", "",
              f"Sitting: `{s['command']}`; commit `{s['commit']}`; machine {s['machine']}; started {s['started']}.  ",
              f"Wall time: {format_hours(wall_s)}.", ""]
    body = (run_dir / f"{name}.md").read_text()
    _write(run_dir / "report.md", ("\n".join(header) + "\n" + body).encode())
    for ext in ("csv", "png"):
        src, dst = run_dir / f"{name}.{ext}", run_dir / f"report.{ext}"
        if src.exists():
            _write(dst, src.read_bytes())
        else:
            dst.unlink(missing_ok=True)  # a reused run directory: no stale file from another table
    _write(run_dir / MARKER, json.dumps({"table": name, "wall_s": wall_s}).encode())
    return run_dir / "report.md"


def read(run_dir: str | Path) -> dict | None:
    """``{"table", "report"}`` of a single-run experiment's directory (what :func:`spacemarl.report.publish` takes), or
    None when ``run_dir`` is not one."""
    marker = Path(run_dir) / MARKER
    if not marker.exists():
        marker = Path(run_dir) / OLD_MARKER
        if not marker.exists():
            return None
    try:
        table = json.loads(marker.read_text())["table"]
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{marker} is not a run report marker ({e}); rerun the experiment into {run_dir}") from e
    report = Path(run_dir) / "report.md"
    if table not in RUN_REPORTS or not report.exists():
        raise ValueError(f"{marker} names {table!r} but {report} is missing or the experiment is unknown "
                         f"(single-run experiments: {', '.join(RUN_REPORTS)}); rerun it into {run_dir}")
    return {"table": table, "report": str(report)}
