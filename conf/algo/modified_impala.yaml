# @package _global_
# Learning scheme (paper Section 3 / 4.3); choose with algo=modified_impala.
# As impala, but each vehicle also learns locally during its route, at the update frequency
# of the shared scheme.
algo: modified_impala
