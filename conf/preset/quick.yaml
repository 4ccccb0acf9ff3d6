# @package _global_
# A scenario in well under an hour on a 2-core machine (target: Scenario II, 5 vehicles,
# shared, under 30 minutes). Routes a quarter of the paper's, updates at the paper's
# 4 per route, smaller networks and batches. Only what differs from the fleet's defaults
# (conf/agent/mpo.yaml, conf/sharing/distill.yaml, ...; docs/usage.md, "Where a default lives").
scenario:
  route_length_s: 2500.0
  n_synth_routes: 20
agent:
  hidden_sizes: [128, 128, 128]
  batch_size: 512
  replay_capacity: 300000
  min_replay_size: 512
sharing:
  regression_iterations: 100
  states_per_agent: 1024
  minibatch_size: 1024
bc_steps: 60000  # clone data and warm-up rollouts, about 18 episodes (docs/learner.md, "Critic warm-up")
fleet:
  size: 5
  num_routes: 20
  update_interval_s: 625.0
  # validated rollback after every route: a vehicle keeps its best policy on its own validation route
  # and reloads it when its policy scores more than fleet.rollback_tolerance below (docs/fleet.md)
  validation_every: 1
