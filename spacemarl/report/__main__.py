"""``python -m spacemarl.report <sweep dir> [--table NAME]``: (re)write report.md / .csv / .png."""
from __future__ import annotations

import argparse
import sys

from spacemarl.report import TABLES, write_report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m spacemarl.report", description=__doc__)
    ap.add_argument("sweep_dir", help="a multirun directory, e.g. multirun/table3_3/2025-01-01_12-00-00")
    ap.add_argument("--table", choices=sorted(TABLES), help="which table (default: read from the sweep)")
    ap.add_argument("--quiet", action="store_true", help="do not print the report")
    args = ap.parse_args(argv)
    try:
        out = write_report(args.sweep_dir, args.table)
    except (FileNotFoundError, ValueError) as e:
        print(f"spacemarl.report: {e}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(out["markdown"])
    print(f"report: {out['report']} ({out['jobs']} jobs, {out['failed_jobs']} not ok)", file=sys.stderr)
    return 1 if out["failed_jobs"] else 0


if __name__ == "__main__":
    sys.exit(main())
