# @package _global_
# Scenario III, quick: 6 vehicles (2 per route type).
fleet:
  size: 6
