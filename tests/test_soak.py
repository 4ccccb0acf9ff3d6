"""benchmarks/soak.py's machinery (issue 32, item 1): its row accounting, its per-process figures and
fits, and the whole soak at smoke scale on local Ray (seconds of fleet time, SIGKILLs every few
seconds). The 30-minute soak itself is a benchmark (docs/fleet.md, "Soak")."""
from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def soak():
    spec = importlib.util.spec_from_file_location("bench_soak", REPO / "benchmarks" / "soak.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_row_accounting_counts_what_was_planted(soak):
    done = {0: 3, 1: 2}  # vehicle 0 checkpointed 3 routes, vehicle 1 two
    whole = [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1)]
    assert soak.row_accounting(whole, done, {0: 2, 1: 1}) == {
        "expected": 5, "present": 5, "duplicated": 0, "missing": 0, "unexpected": 0, "in_checkpoint_only": 0}
    planted = soak.row_accounting(whole + [(1, 0)], done, {0: 2, 1: 1})
    assert planted["duplicated"] == 1 and planted["present"] == 5
    gone = soak.row_accounting([k for k in whole if k != (0, 1)], done, {0: 2, 1: 1})
    assert gone["missing"] == 1 and gone["present"] == 4
    # the newest route's row not yet written, but carried by its checkpoint: not lost (resume writes it)
    stopped = soak.row_accounting([k for k in whole if k != (0, 2)], done, {0: 2, 1: 1})
    assert stopped["missing"] == 0 and stopped["in_checkpoint_only"] == 1
    beyond = soak.row_accounting(whole + [(1, 2)], done, {0: 2, 1: 1})
    assert beyond["unexpected"] == 1


def test_slopes_and_growth_are_taken_within_each_process(soak):
    # Two processes of one actor, 2 MB per route each; the restart drops 500 MB: the slope is still 2.
    points = [(11, x, 100.0 + 2 * x) for x in range(5, 10)] + [(12, x, -400.0 + 2 * x) for x in range(10, 14)]
    assert soak.within_process_slope(points) == pytest.approx(2.0)
    assert soak.within_process_growth(points) == pytest.approx(8.0)
    assert soak.within_process_slope(points[:2]) is None  # too few points to fit
    # A fit starts once the buffer is full, and a restarted process's first route (it warms up) is left out.
    samples = [{"pid": 1, "x": x} for x in (0, 1, 2, 3, 4)] + [{"pid": 2, "x": x} for x in (4, 4, 5, 6)]
    assert [(s["pid"], s["x"]) for s in soak.settled(samples, from_x=2)] == [(1, 2), (1, 3), (1, 4), (2, 5), (2, 6)]
    flat = [(7, x, 30.0 + (x % 2)) for x in range(10)]
    assert soak.within_process_growth(flat) == 1.0 and abs(soak.within_process_slope(flat)) < 0.1


def test_process_figures_come_from_proc(soak, tmp_path):
    before = soak.process_sample(os.getpid())
    with open(tmp_path / "f", "w"):
        during = soak.process_sample(os.getpid())
    assert before["rss_mb"] > 10 and before["anon_mb"] > 0 and before["file_mb"] > 0 and before["shmem_mb"] >= 0
    parts = before["anon_mb"] + before["file_mb"] + before["shmem_mb"]
    assert parts == pytest.approx(before["rss_mb"], rel=0.05)  # the three parts make up the resident set
    assert during["fds"] == before["fds"] + 1
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "b.bin").write_bytes(b"x" * 1000)
    assert soak.folder_bytes(tmp_path / "a") == 1000
    assert soak.process_sample(2**22 + 12345) is None  # no such process
    assert not soak.is_ray_worker(os.getpid()) and not soak.is_ray_worker(2**22 + 12345)  # chaos kills Ray's only


def test_user_overrides_replace_the_soaks(soak):
    merged = soak.merged_overrides(["fleet.size=3", "preset=smoke"], 2000)
    assert "fleet.size=3" in merged and "fleet.size=10" not in merged and "preset=smoke" in merged
    assert "agent.replay_capacity=2000" in merged and "algo=shared" in merged
    with pytest.raises(SystemExit) as exc:
        soak.merged_overrides(["fleet.size"], 2000)
    assert exc.value.code == 2


def test_bad_input_is_refused_naming_the_value(soak, capsys):
    with pytest.raises(SystemExit) as exc:
        soak.parse(["--minutes", "-1"])
    assert exc.value.code == 2 and "--minutes=-1.0: expected a number >= 0" in capsys.readouterr().err
    for overrides, says in ((["fleet.size"], "override 'fleet.size': expected key=value"),
                            (["fleet.size=0"], "invalid configuration: fleet.size=0"),
                            (["ray=serial"], "ray.mode='serial': expected local")):
        with pytest.raises(SystemExit) as exc:
            soak.main(overrides)
        assert exc.value.code == 2 and says in capsys.readouterr().err


@pytest.mark.ray
def test_a_short_soak_counts_every_row_once_and_samples_every_actor(soak, tmp_path, bc_cache):
    run_dir = tmp_path / "run"
    out = soak.main(["--minutes", "0.3", "--kill-every-s", "6", "--replay-capacity", "2000", "--run-dir", str(run_dir),
                     "preset=smoke", "fleet.size=2", f"bc_cache_dir={bc_cache}"])
    assert json.loads(json.dumps(out)) == out  # what it prints
    rows = out["rows"]
    print({k: out[k] for k in ("rows", "routes_per_vehicle", "soak_s")}, out["restarts"]["kill_log"])
    assert rows["expected"] >= 2 and rows["duplicated"] == rows["missing"] == rows["unexpected"] == 0
    assert out["targets"]["rows_lost_or_duplicated_0"]
    assert set(out["rss_mb"]["per_actor"]) == {"vehicle_0", "vehicle_1", "coordinator"}
    assert all(f["samples"] >= 1 and f["first"] > 0 for f in out["rss_mb"]["per_actor"].values())
    assert set(out["rss_parts_mb"]) == {"anon", "file", "shmem"}
    assert all(set(part) == set(out["rss_mb"]["per_actor"]) for part in out["rss_parts_mb"].values())
    assert out["checkpoints"]["max_mb"] > 0 and out["buffer_full_after_routes"] == 2
    assert out["summary"]["interrupted"] is True  # the clock stopped it
    # A row planted twice in the table is counted, and so is one taken out.
    metrics = run_dir / "metrics.parquet"
    table = pq.read_table(metrics)
    pq.write_table(pa.concat_tables([table, table.slice(0, 1)]), metrics)
    assert soak.rows_in_folder(run_dir, 2)["duplicated"] == 1
    pq.write_table(table.slice(1), metrics)
    assert soak.rows_in_folder(run_dir, 2)["missing"] + soak.rows_in_folder(run_dir, 2)["in_checkpoint_only"] == 1
