"""Whether two run folders wrote the same metrics rows: every column both have except the run's id and
its wall clock, compared exactly (NaN equal to NaN), rows matched by (vehicle, route_idx). Prints JSON.

    python benchmarks/lab/same_rows.py RUN_A RUN_B [--out FILE]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

NOT_COMPARED = {"run_id", "wall_time_s"}  # differ between any two runs by construction


def compare(a: Path, b: Path) -> dict:
    ra, rb = (pd.read_parquet(p / "metrics.parquet").sort_values(["vehicle", "route_idx"]).reset_index(drop=True)
              for p in (a, b))
    shared = [c for c in ra.columns if c in rb.columns and c not in NOT_COMPARED]
    only = sorted(set(ra.columns) ^ set(rb.columns))
    differing = {}
    for c in shared:
        x, y = ra[c].to_numpy(), rb[c].to_numpy()
        if x.dtype.kind in "fc" or y.dtype.kind in "fc":
            same = np.array_equal(x.astype(float), y.astype(float), equal_nan=True)
        else:
            same = bool((x == y).all())
        if not same:
            differing[c] = (float(np.nanmax(np.abs(x.astype(float) - y.astype(float))))
                            if x.dtype.kind in "fiu" and y.dtype.kind in "fiu" else "not equal")
    return {"a": str(a), "b": str(b), "rows": [len(ra), len(rb)], "columns_compared": len(shared),
            "columns_in_one_only": only, "differing_columns": differing,
            "identical": len(ra) == len(rb) and not differing}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    for p in (args.a, args.b):
        if not (p / "metrics.parquet").is_file():
            print(f"same_rows: {p}: no metrics.parquet (expected a run folder)", file=sys.stderr)
            return 2
    out = compare(args.a, args.b)
    text = json.dumps(out, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
