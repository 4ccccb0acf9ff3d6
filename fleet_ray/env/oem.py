"""The rule-based "OEM" controller: a table-based shift schedule plus torque tracking of A_des.

It acts from the observation the agent gets ([V, A, A_des, gear, A_des(t-1), gear(t-1)]) and is
memoryless, so a policy network can clone it (the initial policy of every learner).

- Shift schedule: up- and downshift engine speeds per gear, interpolated on the driver's demand
  (0 = cruising/braking, 1 = demand at the IDM's maximum acceleration). An upshift is only taken
  if the engine stays 100 rpm above the downshift line in the next gear (no hunting).
- Torque: feed-forward of the road load and of A_des on a nominal mass (the evaluation mass for
  traction, the heaviest mass of the range for braking, so a light truck over-brakes, never a heavy
  one under-brakes), plus a proportional correction of the last step's tracking error.

The numbers are a `Calibration`. Two are named (docs/simulator.md, "The starting controller"):
`SHIPPED`, the drivability-first calibration every vehicle starts from (paper Sec. 4.2: "an
identical sub-optimal policy, reminiscent of an OEM policy shipped with the vehicles"): it holds
each gear to high engine speeds for power reserve; and `REFERENCE`, the balanced table this
simulator was first calibrated with. `benchmarks/oem_tuning.py` grid-searches the calibration on
training routes for the reward (the headroom anchor).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fleet_ray.env import powertrain as pt
from fleet_ray.env.config import EnvConfig
from fleet_ray.validation import require

HUNT_MARGIN_RPM = 100.0


@dataclass(frozen=True)
class Calibration:
    """Shift speeds [rpm] at driver demand 0 and 1 (linear between) and the torque feedback gain."""

    upshift_rpm: tuple[float, float]
    downshift_rpm: tuple[float, float]
    feedback_gain: float  # fraction of the last step's acceleration error added to the demand

    def __post_init__(self) -> None:
        for name in ("upshift_rpm", "downshift_rpm"):
            lo, hi = getattr(self, name)
            require(pt.IDLE_RPM <= lo <= pt.GOVERNED_RPM and pt.IDLE_RPM <= hi <= pt.GOVERNED_RPM, name,
                    (lo, hi), f"engine speeds in [{pt.IDLE_RPM}, {pt.GOVERNED_RPM}] rpm")
        require(self.downshift_rpm[0] < self.upshift_rpm[0] and self.downshift_rpm[1] < self.upshift_rpm[1],
                "downshift_rpm", self.downshift_rpm, f"below upshift_rpm {self.upshift_rpm} at both demands")
        require(0.0 <= self.feedback_gain <= 2.0, "feedback_gain", self.feedback_gain, "a gain in [0, 2]")


REFERENCE = Calibration(upshift_rpm=(1350.0, 1750.0), downshift_rpm=(950.0, 1150.0), feedback_gain=0.25)
SHIPPED = Calibration(upshift_rpm=(1750.0, 1950.0), downshift_rpm=(950.0, 1150.0), feedback_gain=0.25)
# The headroom anchor: the best of benchmarks/oem_tuning.py's grid on Scenario II *training* routes
# for the shipped reward weights (docs/simulator.md, "The starting controller and its headroom").
TUNED = Calibration(upshift_rpm=(1250.0, 1550.0), downshift_rpm=(800.0, 1000.0), feedback_gain=0.1)


def tuned_calibration() -> Calibration:
    """The grid-searched rule-based anchor (TUNED); benchmarks/oem_tuning.py re-derives it."""
    return TUNED


class OEMController:
    """policy(obs) -> env action: (np.array([wheel_torque_nm], float32), gear change index 0/1/2)."""

    def __init__(self, config: EnvConfig | None = None, calibration: Calibration = SHIPPED):
        c = config if config is not None else EnvConfig()
        require(isinstance(calibration, Calibration), "calibration", type(calibration).__name__, "a Calibration")
        self.config, self.calibration = c, calibration
        self._rpm_per_mps = pt.rpm_per_mps(c.final_drive_ratio, c.wheel_radius_m)
        rot = tuple(pt.rotating_mass_kg(r, c.wheel_radius_m) for r in pt.total_ratios(c.final_drive_ratio))
        self._m_drive = tuple(c.eval_mass_kg + m for m in rot)
        self._m_brake = tuple(c.mass_range_kg[1] + m for m in rot)
        self._f_roll = c.eval_mass_kg * pt.G * c.rolling_coefficient
        self._aero = 0.5 * c.air_density * c.drag_coefficient * c.frontal_area_m2
        self._t_max = float(c.max_wheel_torque_nm)

    def gear_change(self, speed: float, demand_mps2: float, gear: int) -> int:
        """-1, 0 or +1 from the shift table."""
        cal = self.calibration
        d = min(max(demand_mps2 / self.config.idm_max_accel, 0.0), 1.0)
        up = cal.upshift_rpm[0] + d * (cal.upshift_rpm[1] - cal.upshift_rpm[0])
        down = cal.downshift_rpm[0] + d * (cal.downshift_rpm[1] - cal.downshift_rpm[0])
        rpm = speed * self._rpm_per_mps[gear]
        if gear > 1 and rpm < down:
            return -1
        if gear < pt.N_GEARS and rpm > up and speed * self._rpm_per_mps[gear + 1] > down + HUNT_MARGIN_RPM:
            return 1
        return 0

    def wheel_torque(self, speed: float, accel: float, demand: float, demand_prev: float, gear: int) -> float:
        """Feed-forward road load + nominal-mass demand, with feedback on the last tracking error."""
        target = demand + self.calibration.feedback_gain * (demand_prev - accel)
        mass = self._m_drive[gear] if target >= 0.0 else self._m_brake[gear]
        force = mass * target + (self._f_roll + self._aero * speed * speed if speed > 0.05 else 0.0)
        torque = force * self.config.wheel_radius_m
        return min(max(torque, -self._t_max), self._t_max)

    def act(self, obs) -> tuple[np.ndarray, int]:
        speed, accel, demand, gear, demand_prev = (float(x) for x in obs[:5])
        g = int(round(gear))
        torque = self.wheel_torque(speed, accel, demand, demand_prev, g)
        return np.array([torque], dtype=np.float32), self.gear_change(speed, demand, g) + 1

    __call__ = act
