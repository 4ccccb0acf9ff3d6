# Group-policy regression on the coordinator (paper Section 3.2, Eqs. regression/reg_disc/
# reg_cont) at the default short scale; preset=paper sets Appendix B (300 iterations, B=3072, M=30).
regression_iterations: 50
states_per_agent: 512  # B states each vehicle sends
num_action_samples: 10  # M actions for V_i(s)
minibatch_size: 512
# V_i(s) of Eq. (value) from the agent's own policy, not uniform over the action space (the paper's reading):
# with uniform actions the advantage weights' effective sample size was 0.02-0.8 % of the pooled states,
# the group policy was fitted to a handful of states and pulled every vehicle's torque by up to 1.7 nats
# (docs/sharing.md, "Advantage weights"). The dataclass default stays the paper's "uniform".
value_action_sampling: policy
