# Scenario I: diverse real routes (25 shipped real cycles); evaluation route = 3 routes of
# differing speed distributions merged. Paper fleet: 5 vehicles, 100 routes.
name: s1_diverse
route_length_s: 1000.0
