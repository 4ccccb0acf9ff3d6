# @package _global_
# A scenario in well under an hour on a 2-core machine (target: Scenario II, 5 vehicles,
# shared, under 30 minutes). Routes a quarter of the paper's, updates at the paper's
# 4 per route, smaller networks and batches.
scenario:
  route_length_s: 2500.0
  n_synth_routes: 20
agent:
  hidden_sizes: [128, 128, 128]
  batch_size: 512
  num_batches: 20  # 80 policy steps per route: with 5 the gear schedule never moved (docs/learner.md)
  actor_lr: 1.0e-4  # the paper's; 3e-4 gave gains back once 20 batches moved the gear head (docs/learner.md, item 6)
  num_action_samples: 10
  replay_capacity: 300000
  min_replay_size: 512
  # The starting critic: 3 critics warmed up on 60,000 clone transitions (about 18 episodes), the first
  # distilled to their mean. With one critic on 20,000 the seeds' starting gear gaps disagreed in sign
  # and decided each fleet's result (docs/learner.md, item 9).
  bc_critic_ensemble: 3
  # The gear anchor's bound around the clone (not in the paper): from the ensemble start the gear KL
  # reached 0.3 by routes 10-15 in every seed. Over 20 routes on the hold-out route 0.3 closed 82/38/64 %
  # of the headroom, 0.5 84/54/71 %, 1.0 85/65/72 % (its KL stayed below 0.6: it no longer binds). With the
  # reversal inhibit and the upshift floor no bound let the greedy policy hunt (docs/learner.md, item 10).
  anchor_kl_discrete: 1.0
sharing:
  regression_iterations: 100
  states_per_agent: 1024
  num_action_samples: 10
  minibatch_size: 1024
bc_steps: 60000
fleet:
  size: 5
  num_routes: 20
  update_interval_s: 625.0
