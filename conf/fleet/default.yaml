# The fleet: N vehicles, each driving num_routes training routes (work shifts) with a learner
# update every update_interval_s simulated seconds (paper: 10,000 s routes, updates every 2,500 s).
size: 3
num_routes: 4
update_interval_s: 500.0
checkpoint_every: 1
