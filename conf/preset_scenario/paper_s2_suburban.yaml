# @package _global_
# Scenario II at paper scale: 10 vehicles (the paper's Fig. scenario2performance); the sweep
# over 1..20 vehicles is launch/sweep_s2.sh.
fleet:
  size: 10
