"""`python -m fleet_ray.report RUN_DIR... [--out DIR]` (console script: fleet-ray-report)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Sequence

from fleet_ray.validation import ConfigError


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="fleet-ray-report", description=(
        "Turn fleet_ray run folders into the paper's figures (PNG) and a Markdown summary. Every "
        "metrics.parquet at or below the given paths is read (a multirun folder works)."))
    p.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run folders, or folders containing them")
    p.add_argument("--out", default=None, help="output folder (default: RUN_DIR/report for the first RUN_DIR)")
    p.add_argument("--fleet-size", type=int, action="append", default=[], dest="fleet_sizes",
                   help="draw learning curves and distributions only for this fleet size (repeatable)")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    out = Path(args.out) if args.out else Path(args.run_dirs[0]) / "report"
    from fleet_ray.report.summary import write_report  # matplotlib import only once arguments are fine

    try:
        files = write_report(args.run_dirs, out, args.fleet_sizes)
    except ConfigError as exc:
        print(f"fleet-ray-report: {exc}", file=sys.stderr)
        return 2
    print(f"fleet-ray-report: wrote {len(files)} files to {out}")
    for f in files:
        print(f"  {f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
