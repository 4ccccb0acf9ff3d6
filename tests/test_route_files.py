"""Route files (a fleet's own telematics): CSV and Parquet to a 1 Hz Route, and every bad file refused
with a message naming the file, the row and the column; scenario=files; nothing written on refusal."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fleet_ray.routes import ScenarioConfig, build_scenario, load_cycle, read_route_file
from fleet_ray.routes.files import grade_from_elevation
from fleet_ray.validation import ConfigError

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "routes" / "delivery_loop.csv"

# A 1 Hz truth, piecewise linear between knots every 10 s, so that linear resampling from any
# sampling that includes the knots gives it back exactly.
KNOTS_S = np.arange(0, 121, 10)
KNOTS_MPS = np.array([0, 4, 9, 12, 12, 15, 11, 6, 6, 10, 3, 1, 0], dtype=float)
TRUTH_MPS = np.interp(np.arange(121.0), KNOTS_S, KNOTS_MPS)


def _irregular_times(seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.3, 2.5, size=400))])
    return np.unique(np.concatenate([t[t < 120.0], KNOTS_S.astype(float)]))


def _telematics(seed: int = 3) -> pd.DataFrame:
    t = _irregular_times(seed)
    stamps = pd.Timestamp("2026-05-04T06:00:00Z") + pd.to_timedelta(t, unit="s")
    return pd.DataFrame({"timestamp": stamps, "Speed [km/h]": np.interp(t, KNOTS_S, KNOTS_MPS) * 3.6})


def test_csv_and_parquet_with_irregular_timestamps_in_kmh_round_trip_to_the_1hz_route(tmp_path):
    df = _telematics()
    csv_df = df.assign(timestamp=df.timestamp.dt.strftime("%Y-%m-%dT%H:%M:%S.%f"))  # ISO strings in the CSV
    csv_df.to_csv(tmp_path / "a.csv", index=False)
    df.to_parquet(tmp_path / "b.parquet")  # a real timestamp column in Parquet
    for name in ("a.csv", "b.parquet"):
        route = read_route_file(tmp_path / name)
        assert len(route) == 121 and route.name == name.split(".")[0]
        np.testing.assert_allclose(route.speed_mps, TRUTH_MPS, atol=1e-6)
        assert not route.grade_rad.any()


def test_numeric_seconds_units_from_name_or_config_and_grade_in_percent(tmp_path):
    t = _irregular_times()
    v = np.interp(t, KNOTS_S, KNOTS_MPS)
    pd.DataFrame({"time_s": t + 1000.0, "speed_mph": v / 0.44704, "grade_pct": np.full(len(t), 3.0)}).to_csv(
        tmp_path / "mph.csv", index=False)
    r = read_route_file(tmp_path / "mph.csv")
    np.testing.assert_allclose(r.speed_mps, TRUTH_MPS, atol=1e-6)
    np.testing.assert_allclose(r.grade_rad, np.arctan(0.03))
    pd.DataFrame({"t": t, "speed": v * 3.6}).to_csv(tmp_path / "plain.csv", index=False)
    with pytest.raises(ConfigError, match=r"plain.csv.*column 'speed': the speed's unit is not in its name"):
        read_route_file(tmp_path / "plain.csv")
    np.testing.assert_allclose(read_route_file(tmp_path / "plain.csv", speed_unit="km/h").speed_mps, TRUTH_MPS,
                               atol=1e-6)
    with pytest.raises(ConfigError, match=r"its name says mph, but scenario.speed_unit='km/h'"):
        read_route_file(tmp_path / "mph.csv", speed_unit="km/h")


def test_grade_from_elevation_on_a_constant_slope_and_at_standstill():
    speed = np.concatenate([np.full(200, 10.0), np.zeros(30), np.full(200, 10.0)])
    distance = np.concatenate([[0.0], np.cumsum(speed[1:])])
    elevation = 100.0 + 0.04 * distance  # a 4 % climb all along
    grade = grade_from_elevation(distance, elevation)
    np.testing.assert_allclose(grade[20:-20], np.arctan(0.04), atol=1e-9)  # the ends see the smoothing's edge
    assert not grade_from_elevation(np.zeros(50), np.full(50, 7.0)).any()  # never moved: flat


def test_the_example_file_is_the_cycle_it_was_logged_from():
    """examples/routes/delivery_loop.csv: 900 s of the VECTO urban-delivery cycle logged with irregular
    ISO timestamps, km/h and noisy GPS elevation; read back, speed and grade match the cycle."""
    route = read_route_file(EXAMPLE)
    cycle = load_cycle("truck_urban_delivery_18t")
    n = len(route)
    assert 890 <= n <= 900
    assert np.abs(route.speed_mps - cycle.speed_mps[:n]).mean() < 0.05
    assert np.corrcoef(route.grade_rad, cycle.grade_rad[:n])[0, 1] > 0.95


BAD_FILES = {  # name -> (rows to write, the message's pattern)
    "backwards.csv": ({"time_s": [0, 1, 2, 1.5, 3] + list(range(4, 20)), "speed_kmh": [10.0] * 21},
                      r"backwards.csv', row 4, column 'time_s': time 1.5 s .* expected strictly increasing time"),
    "standstill_clock.csv": ({"time_s": [0, 1, 2, 2] + list(range(3, 20)), "speed_kmh": [10.0] * 21},
                             r"row 4, column 'time_s'.*not after"),
    "gap.csv": ({"time_s": list(range(0, 10)) + list(range(40, 50)), "speed_kmh": [10.0] * 20},
                r"gap.csv', row 11, column 'time_s': a gap of 31 s .* scenario.max_gap_s=10 s"),
    "negative.csv": ({"time_s": list(range(20)), "speed_kmh": [10.0] * 7 + [-2.0] + [10.0] * 12},
                     r"negative.csv', row 8, column 'speed_kmh': speed -2 km/h is negative"),
    "absurd.csv": ({"time_s": list(range(20)), "speed_kmh": [10.0] * 12 + [400.0] + [10.0] * 7},
                   r"absurd.csv', row 13, column 'speed_kmh': speed 400 km/h \(111.1 m/s\) is above 70 m/s"),
    "missing_value.csv": ({"time_s": list(range(20)), "speed_kmh": [10.0] * 5 + [None] + [10.0] * 14},
                          r"missing_value.csv', row 6, column 'speed_kmh': .* not a number"),
    "no_speed.csv": ({"time_s": list(range(20)), "rpm": [900.0] * 20},
                     r"no_speed.csv': no speed column \(expected one of .*\); its columns are \['time_s', 'rpm'\]"),
    "no_time.csv": ({"speed_kmh": [10.0] * 20}, r"no_time.csv': no time column"),
    "bad_stamp.csv": ({"timestamp": ["2026-01-01T00:00:00"] * 3 + ["soon"] + ["2026-01-01T00:01:00"],
                       "speed_kmh": [1.0] * 5}, r"bad_stamp.csv', row 4, column 'timestamp': 'soon' is neither"),
    "steep.csv": ({"time_s": list(range(20)), "speed_kmh": [10.0] * 20, "grade_pct": [2.0] * 9 + [80.0] + [2.0] * 10},
                  r"steep.csv', row 10, column 'grade_pct': grade 80 % is 0.675 rad"),
    "short.csv": ({"time_s": [0, 1, 2, 3], "speed_kmh": [1.0] * 4}, r"short.csv': 3 s long, expected at least 10 s"),
}


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_every_bad_file_is_refused_naming_file_row_and_column(tmp_path, name):
    rows, pattern = BAD_FILES[name]
    pd.DataFrame(rows).to_csv(tmp_path / name, index=False)
    with pytest.raises(ConfigError, match=pattern):
        read_route_file(tmp_path / name)


def test_paths_folders_and_scenario_files(tmp_path):
    for seed, name in ((3, "r1.csv"), (4, "r2.parquet")):
        df = _telematics(seed)
        (df.to_csv if name.endswith("csv") else df.to_parquet)(tmp_path / name, **({"index": False} if
                                                                                  name.endswith("csv") else {}))
    (tmp_path / "notes.txt").write_text("not a route")
    cfg = ScenarioConfig(name="files", route_files=[str(tmp_path)], route_length_s=300.0)
    assert [Path(p).name for p in cfg.route_files] == ["r1.csv", "r2.parquet"]  # folder: route files, sorted
    assert all(Path(p).is_absolute() for p in cfg.route_files)
    sc = build_scenario(cfg, fleet_size=3)
    assert sc.eval_route.name == "r1" and [r.name for r in sc.route_set(2)] == ["r1", "r2"]
    shift = sc.sample_training_route(0, np.random.default_rng(0))
    assert len(shift) == 301
    synth = build_scenario(ScenarioConfig(name="files", route_files=[str(tmp_path)], synthesize=True,
                                          n_synth_routes=4, eval_route_file=str(tmp_path / "r2.parquet")), 1)
    assert len(synth.route_set(0)) == 8 and synth.eval_route.name == "r2"
    with pytest.raises(ConfigError, match=r"scenario.route_files: .*nope.csv' does not exist"):
        ScenarioConfig(name="files", route_files=[str(tmp_path / "nope.csv")])
    with pytest.raises(ConfigError, match=r"notes.txt' is a .txt file"):
        ScenarioConfig(name="files", route_files=[str(tmp_path / "notes.txt")])
    with pytest.raises(ConfigError, match=r"scenario.route_files=\[\]: expected at least one"):
        ScenarioConfig(name="files")
    with pytest.raises(ConfigError, match=r"scenario.route_files=.*expected empty unless scenario=files"):
        ScenarioConfig(name="s2_suburban", route_files=[str(tmp_path)])


def test_a_bad_route_file_stops_the_cli_with_its_message_and_writes_nothing(tmp_path):
    rows, _ = BAD_FILES["gap.csv"]
    pd.DataFrame(rows).to_csv(tmp_path / "gap.csv", index=False)
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "fleet_ray.train", "preset=smoke", "ray=serial", "scenario=files",
                           f"scenario.route_files=[{tmp_path / 'gap.csv'}]", f"hydra.run.dir={run_dir}",
                           f"bc_cache_dir={tmp_path / 'bc'}"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path,
                          env=dict(os.environ, PYTHONUNBUFFERED="1"))
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "gap.csv', row 11, column 'time_s': a gap of 31 s" in proc.stderr
    assert not run_dir.exists() and not (tmp_path / "bc").exists()
