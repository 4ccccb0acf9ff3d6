# Hybrid MPO learner of each vehicle (paper Section 3.1, Appendix A) at the default short scale.
# preset=paper sets the Appendix B values (3x256 units, 20 batches of 3072, M=30);
# every field of fleet_ray.agents.config.MPOConfig can be overridden, e.g. agent.actor_lr=3e-4.
hidden_sizes: [64, 64]
batch_size: 256
num_batches: 4
num_action_samples: 10  # M
replay_capacity: 100000
min_replay_size: 256
# Gear E-step by enumeration of the 3 gear actions at the mean torque (docs/learner.md, "Learning that pays off").
discrete_estep: exact
