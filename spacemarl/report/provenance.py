"""Where a report's numbers come from: each sitting of a sweep (the command, the commit, the machine) and
the wall time of its cells, written into the sweep manifest when a multirun starts and printed as the
report's header (issue 17: a published report says how it was produced).
"""
from __future__ import annotations

import os
import platform
import shlex
import subprocess
import sys
import time
from pathlib import Path

import spacemarl

SITTINGS = "sittings"  # key of the sweep manifest: one entry per multirun started into the sweep directory


def git_commit(repo: Path | None = None) -> str:
    """The checkout's HEAD, with ``-dirty`` when tracked files differ from it; ``unknown`` outside git."""
    repo = repo or Path(spacemarl.__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


def machine() -> str:
    """'<cores> cores, <arch>, <os>' of this host, e.g. '2 cores, x86_64, Linux'."""
    return f"{os.cpu_count()} cores, {platform.machine()}, {platform.system()}"


def sitting(argv: list[str] | None = None) -> dict:
    """This process's multirun: command line, commit, machine and start time."""
    argv = sys.argv[1:] if argv is None else argv
    return {"command": "python -m spacemarl.run " + " ".join(shlex.quote(a) for a in argv),
            "commit": git_commit(), "machine": machine(), "started": time.strftime("%Y-%m-%d %H:%M:%S %Z")}


def format_hours(seconds: float) -> str:
    """'1.50 h', '12.3 min' or '42 s'."""
    if seconds >= 3600:
        return f"{seconds / 3600:.2f} h"
    return f"{seconds / 60:.1f} min" if seconds >= 60 else f"{seconds:.0f} s"


def hard_breaks(lines: list[str]) -> list[str]:
    """Markdown lines that render one per line: a trailing double space on all but the last."""
    return [ln + "  " for ln in lines[:-1]] + lines[-1:]


def header_lines(sittings: list[dict], cell_wall_times: list[float]) -> list[str]:
    """The report's provenance block (markdown lines); says so plainly when the sweep recorded none."""
    lines = []
    if not sittings:
        lines.append("Provenance: not recorded (the sweep started before spacemarl recorded its sittings).")
    for i, s in enumerate(sittings, 1):
        tag = f"Sitting {i} of {len(sittings)}" if len(sittings) > 1 else "Sitting"
        note = f" ({s['note']})" if s.get("note") else ""
        lines.append(f"{tag}: `{s.get('command', '?')}`; commit `{s.get('commit', '?')}`; "
                     f"machine {s.get('machine', '?')}; started {s.get('started', '?')}{note}.")
    if cell_wall_times:
        lines.append(f"Wall time: {format_hours(sum(cell_wall_times))} summed over {len(cell_wall_times)} finished "
                     f"cells (longest {format_hours(max(cell_wall_times))}).")
    else:
        lines.append("Wall time: no cell finished.")
    return hard_breaks(lines)
