"""The Hydra config tree: every group composes into a valid RunConfig; bad overrides fail at start-up."""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException, MissingConfigException
from omegaconf import OmegaConf
from omegaconf.errors import ConfigAttributeError, ValidationError

import fleet_ray.train as train
from fleet_ray.agents.config import MPOConfig
from fleet_ray.config import SCHEMES, FleetConfig, RunConfig
from fleet_ray.routes.config import SCENARIOS
from fleet_ray.sharing.config import SharingConfig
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


# ----- where each value lives (docs/usage.md, "Where a default lives") --------------------------------
# The dataclasses hold the library defaults, conf/<group>/*.yaml the fleet's, a preset only what differs
# at its scale. The tests below read each value from the file that sets it, never a copy of it.
PRESETS = (None, "smoke", "quick", "paper")


def _flat(tree: dict, prefix: str = "") -> dict:
    """{dotted key: leaf} of a nested mapping (lists are leaves)."""
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _conf_file(rel: str) -> dict:
    """{dotted key of RunConfig: value} that conf/<rel> sets (a group file is placed under its group
    unless it is `@package _global_`; Hydra's own keys are left out)."""
    path = CONF / rel
    if not path.is_file():
        return {}
    tree = OmegaConf.to_container(OmegaConf.load(path))
    tree.pop("defaults", None), tree.pop("hydra", None)
    group = rel.split("/")[0] if "/" in rel and "@package _global_" not in path.read_text() else ""
    return _flat(tree, f"{group}." if group else "")


def _setters(key: str) -> list[str]:
    """The files under conf/ that set dotted `key`."""
    return sorted(p.relative_to(CONF).as_posix() for p in CONF.rglob("*.yaml")
                  if key in _conf_file(p.relative_to(CONF).as_posix()))


def _layers(preset, scenario: str, algo: str) -> list[dict]:
    """What each file `config` composes for these choices sets, bottom to top (conf/config.yaml's
    defaults list, above the schema's dataclass defaults)."""
    chosen = {"scenario": scenario, "algo": algo, "preset": preset,
              "optional preset_scenario": f"{preset}_{scenario}" if preset else None}
    files = []
    for entry in OmegaConf.to_container(OmegaConf.load(CONF / "config.yaml"))["defaults"]:
        if entry == "_self_":
            files.append("config.yaml")
        elif isinstance(entry, dict):
            (group, option), = entry.items()
            option = chosen.get(group, option)
            if option is not None:
                files.append(f"{group.removeprefix('optional ')}/{option}.yaml")
    return [_conf_file(rel) for rel in files]


@pytest.mark.parametrize("preset", PRESETS)
def test_every_value_comes_from_the_one_layer_that_sets_it(preset):
    """The composed config is the dataclasses' defaults with each file's keys laid over them, bottom to
    top: a value is the top-most layer's that sets it, and the library default where none does."""
    for scenario, algo in [(s, "shared") for s in SCENARIOS] + [("s2_suburban", a) for a in SCHEMES]:
        expected = _flat(dataclasses.asdict(RunConfig()))
        for layer in _layers(preset, scenario, algo):
            expected.update(layer)
        overrides = [f"scenario={scenario}", f"algo={algo}", *([f"preset={preset}"] if preset else [])]
        composed = _flat(dataclasses.asdict(_compose(*overrides)))
        if scenario == "files":  # the example route file _compose adds on the command line
            expected["scenario.route_files"] = composed["scenario.route_files"]
        assert composed == expected, (preset, scenario, algo)


@pytest.mark.parametrize("preset", [p for p in PRESETS if p])
def test_a_preset_sets_only_what_differs_at_its_scale(preset):
    """A preset key whose value the composition already has without the preset (in every scenario) is a
    second home for that default: it is left out. Likewise a preset_scenario key the preset already has."""
    below = {scen: _flat(dataclasses.asdict(_compose(f"scenario={scen}"))) for scen in SCENARIOS}
    own = _conf_file(f"preset/{preset}.yaml")
    restated = [key for key, value in own.items() if all(below[scen][key] == value for scen in SCENARIOS)]
    assert restated == [], f"conf/preset/{preset}.yaml restates the defaults of {restated}"
    for scen in SCENARIOS:
        without = {**below[scen], **own}
        restated = [k for k, v in _conf_file(f"preset_scenario/{preset}_{scen}.yaml").items() if without[k] == v]
        assert restated == [], f"conf/preset_scenario/{preset}_{scen}.yaml restates {restated}"


def _imports_torch(modules: str) -> bool:
    """Whether `import <modules>` in a fresh interpreter imports torch."""
    code = f"import sys, {modules}; print('torch' in sys.modules)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout.strip() == "True"


def test_the_agents_package_and_the_scheme_table_import_without_torch():
    """fleet_ray.agents imports its torch modules on first use (module __getattr__), so its config and
    the scheme table are read without torch, as fleet_ray.train's start-up checks need."""
    assert not _imports_torch("fleet_ray.agents, fleet_ray.agents.config, fleet_ray.schemes")


def test_the_config_imports_without_torch():
    """fleet_ray.sharing imports its learners on first use as fleet_ray.agents does, so the run's config
    (and a CLI's argument checks) load without torch; the lazy names still resolve."""
    assert not _imports_torch("fleet_ray.config, fleet_ray.schemes")
    assert _imports_torch("fleet_ray.sharing; fleet_ray.sharing.GroupPolicyLearner, fleet_ray.sharing.CentralLearner")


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
    assert max(cfg.agent.hidden_sizes) <= 32 and cfg.agent.batch_size * cfg.agent.num_batches <= 128
    assert cfg.agent.num_action_samples <= 4 and cfg.sharing.num_action_samples <= 4
    assert cfg.sharing.regression_iterations <= 10 and cfg.sharing.states_per_agent <= 64
    assert cfg.fleet.size * cfg.fleet.num_routes <= 4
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


def test_the_group_kl_keeps_the_librarys_free_band_and_a_variant_composes():
    """The free band eps_g around the group policy is MPOConfig's, at every scale: no file of the
    config tree sets it (docs/learner.md, "The Appendix B symbols the paper does not define")."""
    for key in ("agent.group_kl_tolerance_discrete", "agent.group_kl_tolerance_continuous"):
        assert _setters(key) == [], key
    for preset in PRESETS:
        cfg = _compose(*([f"preset={preset}"] if preset else []))
        assert (cfg.agent.group_kl_tolerance_discrete, cfg.agent.group_kl_tolerance_continuous) == (
            MPOConfig().group_kl_tolerance_discrete, MPOConfig().group_kl_tolerance_continuous), preset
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


def test_the_fleet_picks_the_sample_pass_dtype_at_every_scale_and_the_library_keeps_its_own():
    """The sample pass's dtype is a fleet default (conf/agent/mpo.yaml), not a scale's, and differs from
    MPOConfig's (docs/learner.md, "Defaults and why")."""
    assert _setters("agent.sample_eval_dtype") == ["agent/mpo.yaml"]
    fleet = _conf_file("agent/mpo.yaml")["agent.sample_eval_dtype"]
    assert fleet != MPOConfig().sample_eval_dtype
    assert _compose("preset=paper").agent.sample_eval_dtype == fleet


def test_the_fleet_takes_the_group_value_from_its_own_default_and_the_library_keeps_the_papers():
    """Where V_i(s) of Eq. (value) draws its actions is a fleet default (conf/sharing/distill.yaml: from
    the agents' own policies), for every scheme and scale; SharingConfig keeps the paper's reading
    (docs/sharing.md, "Advantage weights")."""
    assert _setters("sharing.value_action_sampling") == ["sharing/distill.yaml"]
    fleet = _conf_file("sharing/distill.yaml")["sharing.value_action_sampling"]
    assert fleet != SharingConfig().value_action_sampling
    assert _compose("preset=paper").sharing.value_action_sampling == fleet
    assert _compose("algo=modified_impala").sharing.value_action_sampling == fleet


def test_the_starting_point_takes_its_own_seed_when_given(monkeypatch):
    """bc_seed (null = the run seed) chooses the seed of the clone and its warmed-up critic, so fleets of
    different run seeds can start from one starting point (docs/learner.md, "Behaviour cloning"); a
    negative one is refused naming the key."""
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


def test_the_fleet_starts_from_an_ensemble_critic_and_smoke_from_one():
    """The ensemble start (K warmed-up critics on the clone's rollouts; docs/learner.md, "Critic
    warm-up") is the fleet's default (conf/agent/mpo.yaml): the default run, quick and paper start from
    it, quick and paper on more clone transitions, alike; the smoke preset keeps the library's one critic."""
    assert _setters("agent.bc_critic_ensemble") == ["agent/mpo.yaml", "preset/smoke.yaml"]
    default, quick, paper = _compose(), _compose("preset=quick"), _compose("preset=paper")
    assert (quick.agent.bc_critic_ensemble, quick.bc_steps) == (paper.agent.bc_critic_ensemble, paper.bc_steps)
    assert default.agent.bc_critic_ensemble == paper.agent.bc_critic_ensemble > MPOConfig().bc_critic_ensemble
    assert paper.bc_steps > RunConfig().bc_steps
    assert _compose("preset=smoke").agent.bc_critic_ensemble == MPOConfig().bc_critic_ensemble


def test_the_fleet_widens_the_gear_anchor_and_smoke_keeps_the_library_bound():
    """With the ensemble start the fleet's default (conf/agent/mpo.yaml) widens the gear anchor's bound,
    which the default run, quick and paper share (docs/learner.md, "The anchor"); the smoke preset keeps
    MPOConfig's. The anchor's regression test (tests/test_anchor.py) holds the trap off at both bounds."""
    assert _setters("agent.anchor_kl_discrete") == ["agent/mpo.yaml", "preset/smoke.yaml"]
    default, quick, paper = (_compose(*([f"preset={p}"] if p else [])).agent.anchor_kl_discrete
                             for p in ("", "quick", "paper"))
    assert default == quick == paper > MPOConfig().anchor_kl_discrete
    assert _compose("preset=smoke").agent.anchor_kl_discrete == MPOConfig().anchor_kl_discrete


def test_only_the_paper_preset_compiles_the_bf16_elu():
    """The compiled ELU's cost per process pays back only at paper scale (docs/learner.md, "Defaults and
    why"): off in the library, on in preset=paper only, for the learner and the coordinator alike."""
    for key in ("agent.fused_elu", "sharing.fused_elu"):
        assert _setters(key) == ["preset/paper.yaml"], key
    assert MPOConfig().fused_elu is False and SharingConfig().fused_elu is False
    paper = _compose("preset=paper")
    assert paper.agent.fused_elu is True and paper.sharing.fused_elu is True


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
    # a new runtime even beside a `ray start` cluster or a stale /tmp/ray/ray_current_cluster
    assert calls[-1]["address"] == "local"


def test_the_quick_and_paper_presets_validate_after_every_route_and_the_default_run_does_not():
    """The validated rollback (docs/fleet.md) is set by the two presets that run past the learner's peak
    (conf/preset/quick.yaml, paper.yaml); the 8-route default run and smoke keep FleetConfig's 0 (off)."""
    assert _setters("fleet.validation_every") == ["preset/paper.yaml", "preset/quick.yaml"]
    assert _compose("preset=quick").fleet.validation_every == _compose("preset=paper").fleet.validation_every == 1
    assert _compose().fleet.validation_every == _compose("preset=smoke").fleet.validation_every == 0
    assert _compose("preset=quick").fleet.rollback_tolerance == FleetConfig().rollback_tolerance


def test_a_negative_validation_interval_or_tolerance_is_refused_naming_the_key():
    with pytest.raises(ConfigError, match=r"fleet\.validation_every=-1.*an integer >= 0 \(0 = off\)"):
        _compose("fleet.validation_every=-1")
    with pytest.raises(ConfigError, match=r"fleet\.rollback_tolerance=-0\.1"):
        _compose("fleet.rollback_tolerance=-0.1")
