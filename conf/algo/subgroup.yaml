# @package _global_
# Learning scheme: the shared scheme with K group policies (paper Sec. 6, future work); algo=subgroup.
# The coordinator clusters the vehicles by the states they visit (their routes) and distils one
# group policy per subgroup; each vehicle regularises towards its own subgroup's (docs/sharing.md).
# sharing.num_subgroups=1 is exactly algo=shared.
algo: subgroup
sharing:
  num_subgroups: 3
