"""fleet_ray: fleets of trucks learning a powertrain controller with deep RL on Ray.

A regular package (not a namespace package), so that one copy of it is imported whole: with
`ray job submit --working-dir .` on an image that has fleet_ray installed, the uploaded tree's
code and its configs (`fleet_ray.train.config_dir`) are used together, never the upload's code
with the image's conf/. Start reading at fleet_ray/core.py.
"""
