# Scenario III: adaptation. Routes synthesised per type (urban / suburban / highway), each
# vehicle trains on one type; evaluation route = 10 % urban, 45 % suburban, 45 % highway.
# Paper fleet: 15 vehicles (5 per type), 60 routes.
name: s3_adaptation
n_synth_routes: 10
route_length_s: 1000.0
