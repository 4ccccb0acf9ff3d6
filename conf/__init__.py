"""fleet_ray's Hydra configs, installed as the package `fleet_ray.conf` (see pyproject.toml); found
by path, beside the running code, by fleet_ray.train.config_dir."""
