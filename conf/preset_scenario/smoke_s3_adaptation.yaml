# @package _global_
# Scenario III, smoke: 3 vehicles (one per route type: urban, suburban, highway).
fleet:
  size: 3
