"""The fleet: vehicles, the coordinator, the five schemes (fleet_ray/schemes.py), serial and Ray runners."""
from fleet_ray.fleet.run import run

__all__ = ["run"]
