"""``python -m spacemarl.report <sweep dir> [--table NAME] [--carry-over DIR] [--publish DIR]``: (re)write
report.md / .csv / .png; with ``--carry-over docs/results`` fill the cells the sweep did not run from the
published report; with ``--publish docs/results`` also copy them to ``docs/results/<table>/``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from spacemarl.report import TABLES, publish, write_report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m spacemarl.report", description=__doc__)
    ap.add_argument("sweep_dir", help="a multirun directory, e.g. multirun/table3_3/2025-01-01_12-00-00, or the "
                    "run directory of a single-run experiment (a chapter-5 game table, fig4_2)")
    ap.add_argument("--table", choices=sorted(TABLES), help="which table (default: read from the sweep)")
    ap.add_argument("--quiet", action="store_true", help="do not print the report")
    ap.add_argument("--carry-over", metavar="DIR", help="fill the cells this sweep did not run from the report "
                    "published in DIR (docs/results or docs/results/<table>), each marked; see spacemarl.report.carry")
    ap.add_argument("--publish", metavar="DIR", help="also copy the report files to DIR/<table>/ "
                    "(e.g. docs/results)")
    args = ap.parse_args(argv)
    from spacemarl.report import run_report
    try:
        single = run_report.read(args.sweep_dir)
        if single is not None:  # a single-run experiment (chapter 5, figure 4.2): its report is written by the run
            if args.carry_over is not None:
                raise ValueError(f"--carry-over does not apply to {args.sweep_dir}: it holds the single-run "
                                 f"experiment {single['table']}'s report, which has no cells to carry")
            if args.table is not None:
                raise ValueError(f"--table {args.table} does not apply to {args.sweep_dir}: it holds the "
                                 f"single-run experiment {single['table']}'s report")
            if args.publish:
                print(f"published: {publish(single, args.publish)}", file=sys.stderr)
            if not args.quiet:
                print(Path(single["report"]).read_text())
            return 0
        out = write_report(args.sweep_dir, args.table, args.carry_over)
        if args.publish:
            print(f"published: {publish(out, args.publish)}", file=sys.stderr)
    except (FileNotFoundError, ValueError) as e:
        print(f"spacemarl.report: {e}", file=sys.stderr)
        return 2
    if not args.quiet:
        print(out["markdown"])
    carried = f", {out['carried_cells']} cells carried over" if out["carried_cells"] else ""
    print(f"report: {out['report']} ({out['jobs']} jobs, {out['failed_jobs']} not ok{carried})", file=sys.stderr)
    return 1 if out["failed_jobs"] else 0


if __name__ == "__main__":
    sys.exit(main())
