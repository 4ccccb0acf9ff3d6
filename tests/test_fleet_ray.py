"""The fleet on a real local Ray runtime: every scheme, async group versions, resources (faults: test_faults.py)."""
from __future__ import annotations

import pandas as pd
import pytest

from fleet_ray.config import SCHEMES
from fleet_ray.schemes import scheme
from fleet_ray.fleet import run
from fleet_config import tb_tags, tiny_config

pytestmark = pytest.mark.ray


@pytest.fixture(scope="module")
def ray_runtime():
    """One embedded runtime for the module (run() reuses a runtime that is already up)."""
    import ray

    from fleet_ray.config import RayConfig
    from fleet_ray.fleet.ray_runner import init_ray

    init_ray(RayConfig(mode="local"))
    yield ray
    ray.shutdown()


@pytest.mark.parametrize("algo", SCHEMES)
def test_ray_runner_each_scheme(algo, tmp_path, bc_cache, ray_runtime):
    # The schemes whose vehicles read the group policy drive the whole single_route cycle: the check
    # that they pick up newer versions as the run goes on needs the coordinator to have updated while
    # a vehicle evaluated and began its next route. The others evaluate on a 200 s cut of it (short_eval:
    # the same training routes; most of a run's time was the evaluation).
    cfg = tiny_config(algo, bc_cache, mode="local", short_eval=not scheme(algo).regularised_by_group)
    summary = run(cfg, tmp_path, quiet=True)
    m = pd.read_parquet(tmp_path / "metrics.parquet")
    assert sorted(zip(m.vehicle, m.route_idx)) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert summary["rows"] == 4 and summary["actor_restarts"] == 0
    spent = summary["loop_cpu_s"]  # where the loop's CPU went (every process's CPU times, through psutil)
    assert set(spent) == {"vehicle_processes", "coordinator_process", "driver", "idle", "other_processes"}
    assert spent["vehicle_processes"] > 0 and spent["idle"] >= 0 and spent["driver"] >= 0
    assert (spent["coordinator_process"] > 0) == scheme(algo).has_coordinator
    # the vehicle processes ran at least the compute their vehicles measured themselves
    assert spent["vehicle_processes"] + spent["coordinator_process"] >= 0.9 * summary["busy_cpu_s"]
    tags = tb_tags(tmp_path / "tb")
    assert {"fleet/reward_per_step_mean", "vehicle_1/mpg", "vehicle_0/policy_lag"} <= tags
    t = pd.read_parquet(tmp_path / "timings.parquet")
    if scheme(algo).regularised_by_group:  # shared, subgroup, peer
        versions = m.sort_values(["vehicle", "route_idx"]).groupby("vehicle").group_version.apply(list)
        for vs in versions:  # each vehicle picks up newer group versions as the run goes on
            assert vs[0] >= 0 and vs[1] > vs[0]
        # the coordinator's group updates; algo=peer: each vehicle's own fits (tests/test_peer.py)
        assert (t.kind == ("group_update" if scheme(algo).has_coordinator else "peer_update")).sum() >= 2
        assert "vehicle_0/learner/kl_group_d" in tags
    if scheme(algo).sends_experience:  # impala, modified_impala
        assert (t.kind == "central_update").sum() >= 1


def test_a_fleet_that_does_not_fit_the_local_cpus_is_refused(tmp_path, bc_cache, ray_runtime):
    from fleet_ray.validation import ConfigError

    cfg = tiny_config("shared", bc_cache, mode="local")
    cfg.ray.num_cpus_per_vehicle = 1.5  # 2 x 1.5 + 0.25 > the runtime's CPUs
    with pytest.raises(ConfigError, match=r"ray.num_cpus_per_vehicle=1.5, ray.num_cpus_coordinator=0.25: 2 vehicles \(1.5 CPU each\) "
                       r"\+ coordinator \(0.25\) need 3.25 CPUs"):
        run(cfg, tmp_path, quiet=True)


def test_unset_cpu_shares_fit_the_local_runtime_and_set_ones_are_kept(bc_cache):
    from fleet_ray.fleet.ray_runner import check_fits, cpu_shares

    cfg = tiny_config("shared", bc_cache, mode="local", size=20)
    cfg.ray.num_cpus_per_vehicle = cfg.ray.num_cpus_coordinator = None
    vehicle, coord = cpu_shares(cfg, have_cpus=2.0)
    assert vehicle == coord == 0.0952  # 2 CPUs / 21 actors, rounded down to Ray's 4 decimals
    check_fits(cfg, (vehicle, coord), 2.0)
    assert cpu_shares(cfg, have_cpus=16.0) == (0.1, 0.1)  # room: the default share
    assert cpu_shares(cfg, have_cpus=None) == (0.1, 0.1)  # a cluster: not scaled down
    cfg.ray.num_cpus_coordinator = 1.0  # a set share is kept, the rest share what is left
    assert cpu_shares(cfg, have_cpus=2.0) == (0.05, 1.0)
    cfg.algo = "individual"  # no coordinator: the vehicles share all of it
    cfg.ray.num_cpus_coordinator = None
    assert cpu_shares(cfg, have_cpus=2.0) == (0.1, 0.1)
    cfg.fleet.size = 40
    assert cpu_shares(cfg, have_cpus=2.0)[0] == 0.05


def test_cpu_spent_splits_the_machine_between_process_groups():
    """cpu_spent on hand-made snapshots; cpu_snapshot sees this process's own CPU time grow."""
    import os
    import time

    from fleet_ray.fleet.ray_runner import cpu_snapshot, cpu_spent

    start = {"machine_busy": 100.0, "idle": 50.0,
             "procs": {1: ("python", 10.0), 2: ("python", 5.0), 3: ("raylet", 1.0), 4: ("driver", 1.0), 9: ("gone", 3.0)}}
    end = {"machine_busy": 130.0, "idle": 60.0,
           "procs": {1: ("python", 20.0), 3: ("raylet", 3.0), 4: ("driver", 2.0), 5: ("gcs_server", 0.5),
                     6: ("python", 4.0)}}  # 2 died (its actor came back as 6), 9 is gone
    spent, busiest = cpu_spent(start, end, {"vehicle_processes": [1, 2], "driver": [4]})
    assert spent == {"vehicle_processes": 10.0, "driver": 1.0, "idle": 10.0, "other_processes": 19.0}
    assert busiest == {"python": 4.0, "raylet": 2.0, "gcs_server": 0.5}
    assert cpu_spent(None, end, {}) == ({}, {})
    a = cpu_snapshot()
    if a is None:
        pytest.skip("psutil cannot read the CPU times here")
    t0 = time.process_time()
    while time.process_time() - t0 < 0.3:
        pass
    b = cpu_snapshot()
    spent, _ = cpu_spent(a, b, {"me": [os.getpid()]})
    assert spent["me"] >= 0.2 and spent["idle"] >= 0
