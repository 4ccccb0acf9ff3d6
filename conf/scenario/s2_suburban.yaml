# Scenario II: scalability. Training routes synthesised (Markov chain) from one representative
# suburban cycle, which is also the evaluation route. Paper fleets: 1..20 vehicles, 100 routes.
name: s2_suburban
n_synth_routes: 10
route_length_s: 1000.0
