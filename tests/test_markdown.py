"""One Markdown table writer (issue 31, item 8): the report's summary.md and fleet-ray-eval's table
both come from fleet_ray.report.markdown.markdown_table, which formats each column as asked."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from fleet_ray import evaluation
from fleet_ray.report import markdown, summary
from fleet_ray.report.markdown import markdown_table

PACKAGE = Path(markdown.__file__).resolve().parents[1]


def test_there_is_one_markdown_table_writer_and_both_tables_use_it():
    defs = [p.relative_to(PACKAGE).as_posix() for p in PACKAGE.rglob("*.py")
            if re.search(r"^def markdown_table\(", p.read_text(), flags=re.M)]
    assert defs == ["report/markdown.py"]
    assert summary.markdown_table is markdown_table and evaluation.markdown_table is markdown_table


def test_floats_formats_headers_and_alignment():
    df = pd.DataFrame({"run": ["a", "b"], "n": [3, 12], "x": [0.123456, float("nan")], "ok": [True, False],
                       "hit": [0, 1]})
    text = markdown_table(df, ".3g", formats={"hit": lambda v: "yes" if v else "no"}, headers={"n": "routes"})
    assert text.splitlines() == ["| run | routes | x | ok | hit |", "|---|---:|---:|---|---|",
                                 "| a | 3 | 0.123 | True | no |", "| b | 12 | nan | False | yes |"]
    assert markdown_table(pd.DataFrame({"v": np.array([1.5], dtype=np.float32)}), ".2f").endswith("| 1.50 |")


def test_the_evaluation_table_reads_as_before():
    table = pd.DataFrame([dict(controller="oem", reward_per_step=-0.286, mpg=6.8939, accel_rmse=0.0912,
                               shifts_per_km=2.6322, fuel_g=4321.6, distance_km=16.2, collisions=0, checkpoint=""),
                          dict(controller="vehicle_0", reward_per_step=-2.75, mpg=4.93, accel_rmse=1.4475,
                               shifts_per_km=31.29, fuel_g=1234.4, distance_km=3.1, collisions=1, checkpoint="c.pt")])
    assert evaluation.table_markdown(table).splitlines() == [
        "| controller | reward/step | MPG | accel RMSE [m/s²] | shifts/km | fuel [g] | distance [km] | collision |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
        "| oem | -0.2860 | 6.89 | 0.091 | 2.63 | 4322 | 16.20 | no |",
        "| vehicle_0 | -2.7500 | 4.93 | 1.448 | 31.29 | 1234 | 3.10 | yes (run ended) |"]
