"""The Hydra config tree: every group composes into a valid RunConfig; bad overrides fail at start-up."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException, MissingConfigException
from omegaconf.errors import ConfigAttributeError, ValidationError

import fleet_ray.train as train
from fleet_ray.config import SCHEMES, RunConfig
from fleet_ray.routes.config import SCENARIOS
from fleet_ray.validation import ConfigError

CONF = Path(train.CONF_DIR)
GROUPS = ("scenario", "algo", "agent", "sharing", "fleet", "ray", "preset")


def _options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


EXAMPLE_ROUTE = CONF.parent / "examples" / "routes" / "delivery_loop.csv"


def _compose(*overrides: str) -> RunConfig:
    """The composed, typed config; scenario=files gets the example route file it needs."""
    extra = [f"scenario.route_files=[{EXAMPLE_ROUTE}]"] if "scenario=files" in overrides else []
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return train.to_run_config(compose("config", overrides=[*overrides, *extra]))


def test_groups_cover_the_schemes_scenarios_and_presets():
    assert _options("algo") == sorted(SCHEMES)
    assert _options("scenario") == sorted(SCENARIOS)
    assert _options("preset") == ["paper", "quick", "smoke"]
    assert _options("ray") == ["cluster", "local", "serial"]


@pytest.mark.parametrize("group,option", [(g, o) for g in GROUPS for o in _options(g)])
def test_every_group_option_composes(group, option):
    cfg = _compose(f"{group}={option}")
    assert isinstance(cfg, RunConfig)
    if group == "algo":
        assert cfg.algo == option
    if group == "scenario":
        assert cfg.scenario.name == option
    if group == "ray":
        assert cfg.ray.mode == option


@pytest.mark.parametrize("preset", ["smoke", "quick", "paper"])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_every_preset_composes_with_every_scenario_and_scheme(preset, scenario):
    for algo in SCHEMES:
        cfg = _compose(f"preset={preset}", f"scenario={scenario}", f"algo={algo}")
        assert (cfg.scenario.name, cfg.algo) == (scenario, algo)


def test_defaults_are_a_short_shared_run_on_local_ray():
    cfg = _compose()
    assert (cfg.algo, cfg.ray.mode, cfg.scenario.name) == ("shared", "local", "s2_suburban")
    steps = cfg.fleet.size * cfg.fleet.num_routes * cfg.scenario.route_length_s / cfg.env.dt
    assert steps <= 50_000  # simulated training steps of the whole fleet


def test_smoke_preset_is_tiny():
    cfg = _compose("preset=smoke")
    assert cfg.agent.hidden_sizes == [32, 32] and cfg.agent.batch_size == 64 and cfg.agent.num_batches == 2
    assert cfg.agent.num_action_samples == 4 and cfg.sharing.num_action_samples == 4
    assert cfg.sharing.regression_iterations == 10 and cfg.sharing.states_per_agent == 64
    assert (cfg.fleet.size, cfg.fleet.num_routes) == (2, 2)
    assert 200 <= cfg.scenario.route_length_s <= 400 and 100 <= cfg.fleet.update_interval_s <= 200
    assert _compose("preset=smoke", "scenario=s3_adaptation").fleet.size == 3  # one vehicle per route type


def test_quick_preset_scenario2_has_five_vehicles():
    cfg = _compose("preset=quick", "scenario=s2_suburban", "algo=shared")
    assert cfg.fleet.size == 5
    assert cfg.scenario.route_length_s < 10000.0 and cfg.agent.hidden_sizes != [256, 256, 256]


def test_paper_preset_is_appendix_b():
    cfg = _compose("preset=paper")
    a, s = cfg.agent, cfg.sharing
    assert a.hidden_sizes == [256, 256, 256]
    assert (a.batch_size, a.num_batches, a.num_action_samples) == (3072, 20, 30)
    assert (a.actor_lr, a.critic_lr, a.retrace_steps, a.gamma, a.retrace_lambda) == (1e-4, 5e-4, 6, 0.99, 1.0)
    assert (a.epsilon_mean, a.epsilon_stddev, a.epsilon_discrete) == (0.1, 0.001, 0.1)
    assert (a.tau_critic, a.tau_actor, a.group_kl_discrete, a.group_kl_continuous) == (0.01, 0.95, 0.6, 0.8)
    assert a.replay_capacity == 300_000
    assert (s.regression_iterations, s.group_lr, s.beta, s.states_per_agent) == (300, 5e-4, 0.8, 3072)
    assert (cfg.scenario.route_length_s, cfg.fleet.update_interval_s, cfg.fleet.num_routes) == (10000.0, 2500.0, 100)
    s3 = _compose("preset=paper", "scenario=s3_adaptation")
    assert (s3.fleet.size, s3.fleet.num_routes) == (15, 60)


def test_command_line_beats_presets():
    cfg = _compose("preset=paper", "scenario=s3_adaptation", "fleet.size=7", "agent.hidden_sizes=[8]")
    assert cfg.fleet.size == 7 and cfg.agent.hidden_sizes == [8]


def test_bad_values_raise_typed_errors_in_process():
    with pytest.raises(MissingConfigException):
        _compose("algo=foo")
    with pytest.raises(ConfigCompositionException) as e:
        _compose("fleet.sise=2")
    assert isinstance(e.value.__cause__, ConfigAttributeError) and "sise" in str(e.value.__cause__)
    with pytest.raises(ConfigCompositionException) as e:
        _compose("fleet.size=two")
    assert isinstance(e.value.__cause__, ValidationError)
    with pytest.raises(ConfigError, match=r"fleet\.size=-1"):
        _compose("fleet.size=-1")
    with pytest.raises(ConfigError, match=r"ray\.address"):
        _compose("ray=cluster", "ray.address=")
    with pytest.raises(ConfigError, match=r"variant='a/b'"):
        _compose("variant=a/b")


def test_the_group_kl_keeps_the_papers_free_band_and_a_variant_composes():
    """eps_g = 0.05 (Appendix B) stays the default: round 7 measured 0 worse on the hold-out route
    (docs/learner.md, item 7)."""
    cfg = _compose("preset=quick")
    assert (cfg.agent.group_kl_tolerance_discrete, cfg.agent.group_kl_tolerance_continuous) == (0.05, 0.05)
    assert _compose("variant=eps_g0").variant == "eps_g0"


@pytest.mark.parametrize("override,expected", [
    ("algo=foo", "algo/foo"),
    ("fleet.size=-1", "fleet.size=-1"),
    ("fleet.sise=2", "sise"),
    ("agent.batch_size=lots", "agent.batch_size"),
    ("scenario.name=mars", "scenario.name='mars'"),
    ("preset=huge", "preset/huge"),
])
def test_bad_override_exits_nonzero_naming_it_and_writes_no_outputs(tmp_path, override, expected):
    run_dir = tmp_path / "run"
    env = dict(os.environ, HYDRA_FULL_ERROR="0")
    proc = subprocess.run([sys.executable, "-m", "fleet_ray.train", override, f"hydra.run.dir={run_dir}"],
                          capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    assert proc.returncode != 0
    assert expected in proc.stderr
    assert "Traceback" not in proc.stderr
    left = sorted(p.name for p in run_dir.iterdir()) if run_dir.exists() else []
    assert set(left) <= {".hydra", "train.log"}  # only Hydra's own files
    if (run_dir / "train.log").exists():
        assert (run_dir / "train.log").stat().st_size == 0


@pytest.mark.parametrize("override", ["fleet.sizee=3", "+fleet.sizee=3", "++fleet.sizee=3"])
def test_an_unknown_key_exits_2_naming_it_and_the_nearest_key_and_writes_nothing(tmp_path, override):
    """Issue 31, item 3: Hydra refused `fleet.sizee=3` with exit 1 and its hint `+fleet.sizee=3` ran
    with the typo ignored; both, and `++`, are one line and exit status 2, before any folder exists."""
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "fleet_ray.train", override, f"hydra.run.dir={run_dir}"],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path,
                          env=dict(os.environ, HYDRA_FULL_ERROR="0"))
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.splitlines() == [
        f"fleet-ray-train: invalid configuration: unknown key fleet.sizee (from {override}): expected a key of "
        "the schema fleet_ray.config.RunConfig; the nearest one is fleet.size"]
    assert not run_dir.exists() and proc.stdout == ""


def test_unknown_keys_are_refused_however_they_were_added():
    with pytest.raises(ConfigError, match=r"unknown key agent\.hiden_sizes .*nearest one is agent\.hidden_sizes"):
        train.check_override_keys(["-m", "preset=smoke", "agent.hiden_sizes=[8]", "seed=0,1"])
    with pytest.raises(ConfigError, match=r"unknown key flet\.size \(from ~flet\.size\).*nearest one is fleet\.size"):
        train.check_override_keys(["~flet.size"])
    with pytest.raises(ConfigError, match=r"unknown key sed .*nearest one is seed"):
        train.check_override_keys(["+sed=3"])
    # in the composed tree too (the compose API, benchmarks): `+` adds the key, to_run_config refuses it
    with pytest.raises(ConfigError, match=r"unknown key env\.reward\.fuel: .*nearest one is env\.reward\.fuel_rate"):
        _compose("+env.reward.fuel=2.0")
    # group choices, known keys, Hydra's own keys and list values pass
    train.check_override_keys(["--cfg", "job", "preset=smoke", "fleet=default", "algo=individual", "fleet.size=3",
                               "+bc_seed=1", "env.reward.fuel_rate=2", "fleet.join=[0,1]", "hydra.run.dir=x",
                               "hydra/job_logging=disabled"])


def test_the_fleet_runs_the_sample_pass_at_auto_and_the_library_stays_float32():
    """conf/agent/mpo.yaml picks bf16 where the hardware has it; MPOConfig's own default stays float32
    (docs/learner.md, "Speed": bf16 ended lower on Pendulum-v1 in 3 of 3 seeds)."""
    from fleet_ray.agents import MPOConfig

    assert _compose().agent.sample_eval_dtype == "auto"
    assert _compose("preset=paper").agent.sample_eval_dtype == "auto"
    assert MPOConfig().sample_eval_dtype == "float32"


def test_the_fleet_takes_the_group_value_from_the_agent_policy_and_the_library_stays_uniform():
    """conf/sharing/distill.yaml sets V_i(s) of Eq. (value) from the agents' own policies: with uniform
    actions the advantage weights kept 0.02-0.8 % of the pooled states (docs/sharing.md, "Advantage
    weights"); SharingConfig's own default stays the paper's uniform sampling."""
    from fleet_ray.sharing import SharingConfig

    assert _compose().sharing.value_action_sampling == "policy"
    assert _compose("preset=paper").sharing.value_action_sampling == "policy"
    assert _compose("algo=modified_impala").sharing.value_action_sampling == "policy"
    assert SharingConfig().value_action_sampling == "uniform"


def test_the_starting_point_takes_its_own_seed_when_given(monkeypatch):
    """bc_seed (null = the run seed) chooses the seed of the clone and its warmed-up critic, so fleets of
    different run seeds can start from one starting point (docs/learner.md, item 9); a negative one
    is refused naming the key."""
    import importlib

    run_mod = importlib.import_module("fleet_ray.fleet.run")  # the package's `run` is the function
    seen = []
    monkeypatch.setattr(run_mod, "clone_oem_policy", lambda env, agent, seed, **kw: seen.append(seed))
    run_mod.initial_policy(_compose("seed=4"))
    run_mod.initial_policy(_compose("seed=4", "bc_seed=0"))
    assert seen == [4, 0]
    with pytest.raises(ConfigError, match=r"bc_seed=-1"):
        _compose("bc_seed=-1")
    with pytest.raises(ConfigError, match=r"agent\.bc_critic_ensemble=0.*an integer >= 1"):
        _compose("agent.bc_critic_ensemble=0")


def test_the_quick_and_paper_presets_start_from_an_ensemble_critic_on_60000_steps():
    """Round 9 (docs/learner.md, item 9): on the hold-out route 3 critics on 60,000 clone transitions
    closed 82 / 38 / 64 % of the headroom against 85 / 18 / 42 % for one critic on 20,000. The library
    default and the smoke preset keep one critic."""
    from fleet_ray.agents import MPOConfig

    for preset in ("quick", "paper"):
        cfg = _compose(f"preset={preset}")
        assert (cfg.agent.bc_critic_ensemble, cfg.bc_steps) == (3, 60000), preset
    assert _compose("preset=smoke").agent.bc_critic_ensemble == 1
    assert MPOConfig().bc_critic_ensemble == 1


def test_the_quick_and_paper_presets_widen_the_gear_anchor():
    """Round 10 (docs/learner.md, item 10): from the ensemble start, a gear anchor bound of 1.0 closed
    85 / 65 / 72 % of the hold-out headroom, 0.5 84 / 54 / 71 %, 0.3 82 / 38 / 64 %. The library default
    and the smoke preset keep 0.3; the anchor's regression test (tests/test_anchor.py) holds the trap
    off at 0.3 and at 1.0."""
    from fleet_ray.agents import MPOConfig

    for preset in ("quick", "paper"):
        assert _compose(f"preset={preset}").agent.anchor_kl_discrete == 1.0, preset
    assert _compose("preset=smoke").agent.anchor_kl_discrete == 0.3
    assert MPOConfig().anchor_kl_discrete == 0.3


def test_only_the_paper_preset_compiles_the_bf16_elu():
    """The compiled ELU pays at paper scale (0.86-0.91x the learner update) and costs 3-4 CPU s and
    50-80 MB per process (docs/learner.md, "Speed"): on in preset=paper, off by default and elsewhere."""
    from fleet_ray.agents import MPOConfig
    from fleet_ray.sharing import SharingConfig

    paper = _compose("preset=paper")
    assert paper.agent.fused_elu is True and paper.sharing.fused_elu is True
    for preset in ("smoke", "quick"):
        cfg = _compose(f"preset={preset}")
        assert cfg.agent.fused_elu is False and cfg.sharing.fused_elu is False, preset
    assert _compose().agent.fused_elu is False
    assert MPOConfig().fused_elu is False and SharingConfig().fused_elu is False


def test_embedded_ray_runs_without_its_metrics_unless_asked(monkeypatch):
    """ray=local starts Ray with no metrics and the agent's process sampling once a minute (docs/fleet.md,
    "Overhead"); ray.local_metrics=true keeps Ray's defaults; a reporter interval the user set is kept."""
    from fleet_ray.fleet import ray_runner

    calls = []
    monkeypatch.setattr(ray_runner.ray, "init", lambda **kw: calls.append(kw))
    monkeypatch.delenv("REPORTER_UPDATE_INTERVAL_MS", raising=False)
    cfg = _compose("ray=local")
    assert cfg.ray.local_metrics is False
    ray_runner._ray_init(cfg.ray)
    assert calls[-1]["_system_config"] == {"enable_metrics_collection": False}
    assert os.environ["REPORTER_UPDATE_INTERVAL_MS"] == "60000"
    monkeypatch.setenv("REPORTER_UPDATE_INTERVAL_MS", "2000")
    ray_runner._ray_init(cfg.ray)
    assert os.environ["REPORTER_UPDATE_INTERVAL_MS"] == "2000"
    ray_runner._ray_init(_compose("ray=local", "ray.local_metrics=true").ray)
    assert calls[-1]["_system_config"] == {}
    assert calls[-1]["include_dashboard"] is False and calls[-1]["_node_ip_address"] == "127.0.0.1"
