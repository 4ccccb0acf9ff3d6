# fleet_ray's primary config. The schema is fleet_ray.config.RunConfig, registered in Hydra's
# ConfigStore as `run_schema` (fleet_ray/train.py): every key and type below is checked against
# it at start-up, so a misspelt key or a wrong type fails before anything runs.
#
# Without a preset this is a short shared-learning fleet run on embedded local Ray.
# Scales: preset=smoke (CI, about a minute), preset=quick (a scenario in well under an hour on
# 2 cores), preset=paper (Appendix B hyperparameters; for a cluster / GPUs).
defaults:
  - run_schema
  - scenario: s2_suburban
  - algo: shared
  - agent: mpo
  - sharing: distill
  - fleet: default
  - ray: local
  - _self_
  - preset: null
  # Scale x scenario specifics (e.g. the paper's fleet size and number of routes per scenario);
  # absent combinations are skipped.
  - optional preset_scenario: ${preset}_${scenario}

seed: 0
variant: ""  # a name for an ablation of the scheme; the report shows <algo>/<variant>
resume: false
bc_cache_dir: ""  # "" = ~/.cache/fleet_ray

hydra:
  job:
    chdir: false
  # Run folders go under $FLEET_RAY_OUTPUTS (default: the current folder): set it on a cluster so
  # the outputs outlive the job's working-dir copy (launch/submit.sh does).
  run:
    dir: ${oc.env:FLEET_RAY_OUTPUTS,.}/outputs/${now:%Y-%m-%d_%H-%M-%S}_${scenario.name}_${algo}_n${fleet.size}_s${seed}
  sweep:
    dir: ${oc.env:FLEET_RAY_OUTPUTS,.}/multirun/${now:%Y-%m-%d_%H-%M-%S}_${scenario.name}
    subdir: ${hydra.job.num}_${algo}_n${fleet.size}_s${seed}
  # `fleet-ray-train --help`: Hydra's template, with the groups a user picks from (fleet_ray/train.py,
  # help_groups: conf/preset_scenario/ is left out, as the defaults list picks it) and a word on each.
  help:
    app_name: fleet-ray-train
    header: |
      fleet-ray-train: a fleet of trucks learning a powertrain controller (docs/usage.md).
    template: |
      ${hydra.help.header}
      == Configuration groups ==
      Compose your run from these groups (group=option; preset=smoke / quick / paper sets the scale):

      ${fleet_ray_help_groups:}

      preset_scenario (conf/preset_scenario/) is internal: the values of a preset for one scenario,
      picked from preset and scenario when the file exists; set preset and scenario instead.

      == Config ==
      Override any key below (key=value; -m before the overrides sweeps them). The composed config:

      $CONFIG

      ${hydra.help.footer}
