# Group-policy regression on the coordinator (paper Section 3.2, Eqs. regression/reg_disc/
# reg_cont) at the default short scale; preset=paper sets Appendix B (300 iterations, B=3072, M=30).
regression_iterations: 50
states_per_agent: 512  # B states each vehicle sends
num_action_samples: 10  # M actions for V_i(s)
minibatch_size: 512
# V_i(s) of Eq. (value) from the agent's own policy (V^pi), not uniform over the action space as the paper
# reads and the dataclass default keeps (docs/sharing.md, "Advantage weights").
value_action_sampling: policy
