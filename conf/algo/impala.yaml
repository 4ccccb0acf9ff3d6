# @package _global_
# Learning scheme (paper Section 3 / 4.3); choose with algo=impala.
# One central MPO learner on all vehicles' data; vehicles act with the central policy and are
# reset to it after each route.
algo: impala
