# Single route (paper Fig. scenario1results a): train on the evaluation route with noise,
# evaluate on the same route, deterministic. Paper fleet: 5 vehicles.
name: single_route
route_length_s: 1000.0
