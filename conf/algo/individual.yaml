# @package _global_
# Learning scheme (paper Section 3 / 4.3); choose with algo=individual.
# No sharing at all: every vehicle learns alone (the baseline).
algo: individual
