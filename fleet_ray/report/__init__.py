"""Figures and tables from run folders: `python -m fleet_ray.report RUN_DIR... [--out DIR]`.

load (find run folders, read Parquet) -> stats (pure aggregates) -> figures (PNG) -> summary
(`write_report`, Markdown). Import `fleet_ray.report.summary.write_report` to use it from Python.
"""
