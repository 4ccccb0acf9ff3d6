# @package _global_
# The paper's settings (Section 4.2, Appendix B): 3x256 networks, 20 batches of 3072,
# M = 30, 300 regression iterations, 10,000 s routes with updates every 2,500 s, 100 routes.
# Fleet size / routes per scenario: conf/preset_scenario/paper_*.yaml. Meant for a cluster or
# GPUs (agent.device=cuda sharing.device=cuda ray.num_gpus_per_vehicle=...).
scenario:
  route_length_s: 10000.0
  n_synth_routes: 50
agent:
  hidden_sizes: [256, 256, 256]
  actor_lr: 1.0e-4
  critic_lr: 5.0e-4
  gamma: 0.99
  retrace_lambda: 1.0
  retrace_steps: 6
  batch_size: 3072
  num_batches: 20
  num_action_samples: 30
  epsilon_mean: 0.1
  epsilon_stddev: 0.001
  epsilon_discrete: 0.1
  tau_critic: 0.01
  tau_actor: 0.95
  group_kl_discrete: 0.6
  group_kl_continuous: 0.8
  replay_capacity: 300000
  min_replay_size: 3072
  bc_critic_steps: 1000  # critic warm-up (cached with the clone): 1,000 x 3,072 samples
  bc_critic_ensemble: 3  # 3 warmed-up critics, distilled to their mean (docs/learner.md, "Critic warm-up")
  anchor_kl_discrete: 1.0  # the gear anchor's bound around the clone (docs/learner.md, "The anchor")
  # The bf16 sample passes' ELUs as one compiled kernel: on at this scale only, where its compilation per
  # process pays back (docs/learner.md, "Defaults and why").
  fused_elu: true
sharing:
  beta: 0.8
  regression_iterations: 300
  group_lr: 5.0e-4
  states_per_agent: 3072
  num_action_samples: 30
  minibatch_size: 3072
  fused_elu: true  # the V_i pass's bf16 ELUs, as agent.fused_elu
fleet:
  size: 5
  num_routes: 100
  update_interval_s: 2500.0
bc_steps: 60000  # clone data and warm-up rollouts, about 18 episodes (docs/learner.md, "Critic warm-up")
