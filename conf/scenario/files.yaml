# A fleet's own telematics: CSV / Parquet route files (format: docs/routes.md; an example is
# examples/routes/delivery_loop.csv). Give them on the command line:
#   fleet-ray-train scenario=files 'scenario.route_files=[data/routes]' scenario.eval_route_file=data/eval.csv
# Training routes are work shifts chained from the files (or, with synthesize=true, from
# n_synth_routes Markov-synthesised cycles per file); the evaluation route is eval_route_file,
# else the first file.
name: files
route_files: []
eval_route_file: ""
speed_unit: ""
max_gap_s: 10.0
synthesize: false
n_synth_routes: 10
route_length_s: 1000.0
