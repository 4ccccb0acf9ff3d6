"""fleet_ray's Hydra configs, installed as the package `fleet_ray.conf` (see pyproject.toml)."""
