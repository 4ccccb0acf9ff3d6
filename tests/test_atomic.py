"""Atomic writes: whole files only, with the mode the umask gives a plain open() (issue 31, item 1)."""
from __future__ import annotations

import json
import os
import stat

import pytest
import torch

from fleet_ray.atomic import write_atomic, write_text_atomic
from fleet_ray.fleet.checkpoint import CheckpointDir
from fleet_ray.logging.writers import TIMING_COLUMNS, ParquetTable


@pytest.fixture
def umask():
    """Set the process umask for one test; the previous one is restored after."""
    previous = os.umask(0o022)
    os.umask(previous)
    yield lambda mask: os.umask(mask)
    os.umask(previous)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("mask,expected", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)],
                         ids=["umask022", "umask077", "umask002"])
def test_written_files_get_the_mode_of_a_plain_open(tmp_path, umask, mask, expected):
    umask(mask)
    with open(tmp_path / "plain", "w") as f:
        f.write("x")
    write_text_atomic(tmp_path / "summary.json", json.dumps({"a": 1}))
    assert _mode(tmp_path / "plain") == expected
    assert _mode(tmp_path / "summary.json") == expected


def test_the_run_tables_and_checkpoints_are_readable_by_others_under_umask_022(tmp_path, umask):
    """metrics/timings.parquet and the checkpoints (with their buffer segments) go through write_atomic."""
    umask(0o022)
    table = ParquetTable(tmp_path / "timings.parquet", TIMING_COLUMNS)
    table.flush()
    CheckpointDir(tmp_path / "checkpoints" / "vehicle_0").save(1, {"w": torch.zeros(3)})
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert len(files) == 2
    assert {_mode(p) for p in files} == {0o644}


def test_a_failed_write_leaves_the_old_file_and_no_temporary_file(tmp_path, umask):
    umask(0o022)
    path = tmp_path / "summary.json"
    write_text_atomic(path, "old")

    def fail(f):
        f.write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_atomic(path, fail)
    assert path.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]
