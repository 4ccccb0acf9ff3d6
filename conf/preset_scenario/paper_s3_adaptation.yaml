# @package _global_
# Scenario III at paper scale: 15 vehicles (5 per route type), 60 routes.
fleet:
  size: 15
  num_routes: 60
