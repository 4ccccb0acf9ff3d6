"""The fleet: vehicles, the coordinator, the four schemes, serial and Ray runners."""
from fleet_ray.fleet.run import run

__all__ = ["run"]
