# @package _global_
# The paper's settings (Section 4.2, Appendix B): 3x256 networks, 20 batches of 3072,
# M = 30, 300 regression iterations, 10,000 s routes with updates every 2,500 s, 100 routes.
# Only what differs from the fleet's defaults (conf/agent/mpo.yaml, conf/sharing/distill.yaml,
# conf/fleet/default.yaml, conf/scenario/) is set here; the Appendix B values the library already has
# (learning rates, gamma, Retrace, the epsilons, tau, lambda, beta) are MPOConfig's and SharingConfig's
# defaults (docs/usage.md, "Where a default lives").
# Fleet size / routes per scenario: conf/preset_scenario/paper_*.yaml. Meant for a cluster or
# GPUs (agent.device=cuda sharing.device=cuda ray.num_gpus_per_vehicle=...).
scenario:
  route_length_s: 10000.0
  n_synth_routes: 50
agent:
  hidden_sizes: [256, 256, 256]
  batch_size: 3072
  num_action_samples: 30
  replay_capacity: 300000
  min_replay_size: 3072
  bc_critic_steps: 1000  # critic warm-up (cached with the clone): 1,000 x 3,072 samples
  # The bf16 sample passes' ELUs as one compiled kernel: on at this scale only, where its compilation per
  # process pays back (docs/learner.md, "Defaults and why").
  fused_elu: true
sharing:
  regression_iterations: 300
  states_per_agent: 3072
  num_action_samples: 30
  minibatch_size: 3072
  fused_elu: true  # the V_i pass's bf16 ELUs, as agent.fused_elu
fleet:
  size: 5
  num_routes: 100
  update_interval_s: 2500.0
  # validated rollback after every route: a vehicle keeps its best policy on its own validation route
  # and reloads it when its policy scores more than fleet.rollback_tolerance below (docs/fleet.md)
  validation_every: 1
bc_steps: 60000  # clone data and warm-up rollouts, about 18 episodes (docs/learner.md, "Critic warm-up")
