"""Engine and gearbox data of the simulated truck, and the lookup tables the hot path reads.

Engine: a 12.9-L, ~310-kW (415-hp) heavy-duty diesel, representative of published 13-L ratings
(2,000 N*m peak torque 1,000-1,400 rpm). The fuel-rate table is built from a Willans-line model
(indicated work of brake + friction torque over an indicated efficiency, plus a high-load
enrichment term) and scaled so its maximum over the full-load curve is the paper's 18 g/s.
Numbers and sources: docs/simulator.md. Everything here is computed once per process.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

RPM_TO_RADPS = 2.0 * math.pi / 60.0
G = 9.81  # m/s^2

# Eaton Fuller 10-speed, direct-drive ratio set (docs/simulator.md: why not the overdrive set)
GEAR_RATIOS = (14.78, 11.00, 8.17, 6.00, 4.46, 3.31, 2.46, 1.83, 1.34, 1.00)
N_GEARS = len(GEAR_RATIOS)

IDLE_RPM = 600.0  # idle speed; also the lowest in-gear speed a shift may produce
GOVERNED_RPM = 2100.0  # highest speed a shift may produce; full-load torque falls to 0 at HIGH_IDLE_RPM
HIGH_IDLE_RPM = 2250.0
# Full-load torque curve [rpm], [N*m] (published 13-L heavy-duty ratings, see docs)
FULL_LOAD_RPM = (600.0, 800.0, 1000.0, 1400.0, 1600.0, 1800.0, 2000.0, 2100.0, 2250.0)
FULL_LOAD_NM = (1000.0, 1500.0, 2000.0, 2000.0, 1850.0, 1600.0, 1350.0, 1150.0, 0.0)
# Engine-brake (motoring friction + exhaust brake) torque curve, negative [N*m]
ENGINE_BRAKE_RPM = (600.0, 1000.0, 1400.0, 1800.0, 2250.0)
ENGINE_BRAKE_NM = (-150.0, -250.0, -380.0, -500.0, -600.0)

ENGINE_INERTIA = 2.5  # kg*m^2, engine + flywheel + clutch
WHEEL_INERTIA = 60.0  # kg*m^2, all wheels, tyres and axles together

# Willans-line fuel model
DISPLACEMENT_M3 = 0.0129
LHV_J_PER_G = 42_800.0  # diesel lower heating value
ACCESSORY_NM = 30.0  # fan, alternator, air compressor, steering pump
ETA_INDICATED_PEAK = 0.48
ETA_INDICATED_SPEED_DROP = 0.06  # per (1000 rpm)^2 away from 1,200 rpm
ENRICHMENT = 0.10  # fractional extra fuel at peak torque (smoke-limited high-load operation)
MAX_FUEL_GPS = 18.0  # paper Table 1

# Table grids (uniform, so a lookup is arithmetic, not a search)
RPM_GRID = (IDLE_RPM - 100.0, HIGH_IDLE_RPM + 100.0, 25.0)  # lo, hi, step
NM_GRID = (-700.0, 2100.0, 25.0)


def total_ratios(final_drive: float) -> tuple[float, ...]:
    """Gearbox x final-drive ratio per gear number (index 0 unused, so gear numbers index directly)."""
    return (0.0,) + tuple(r * final_drive for r in GEAR_RATIOS)


def rpm_per_mps(final_drive: float, wheel_radius_m: float) -> tuple[float, ...]:
    """Engine rpm per m/s of vehicle speed in each gear (clutch closed)."""
    return tuple(r / wheel_radius_m / RPM_TO_RADPS for r in total_ratios(final_drive))


def rotating_mass_kg(total_ratio: float, wheel_radius_m: float, clutch_closed: bool = True) -> float:
    """Mass equivalent of the rotating parts at the wheel: (J_w + J_e i^2) / r_w^2 (Eq. (vehicle) M_eff)."""
    engine = ENGINE_INERTIA * total_ratio * total_ratio if clutch_closed else 0.0
    return (WHEEL_INERTIA + engine) / wheel_radius_m ** 2


def friction_torque_nm(rpm: np.ndarray) -> np.ndarray:
    """Friction + pumping + accessory torque [N*m]: FMEP(N) [bar] = 0.8 + 0.25 N/1000 + 0.12 (N/1000)^2."""
    krpm = rpm / 1000.0
    fmep_pa = 1e5 * (0.8 + 0.25 * krpm + 0.12 * krpm**2)
    return fmep_pa * DISPLACEMENT_M3 / (4.0 * math.pi) + ACCESSORY_NM


def willans_fuel_gps(rpm: np.ndarray, torque_nm: np.ndarray) -> np.ndarray:
    """Unscaled fuel rate [g/s] at engine speed and brake torque; 0 when motored (fuel cut-off)."""
    omega = rpm * RPM_TO_RADPS
    eta_i = ETA_INDICATED_PEAK - ETA_INDICATED_SPEED_DROP * (rpm / 1000.0 - 1.2) ** 2
    load = np.clip(torque_nm / max(FULL_LOAD_NM), 0.0, None)
    indicated_w = omega * (torque_nm + friction_torque_nm(rpm))
    return np.maximum(indicated_w, 0.0) / eta_i * (1.0 + ENRICHMENT * load**2) / LHV_J_PER_G


def full_load_torque_nm(rpm: np.ndarray) -> np.ndarray:
    return np.interp(rpm, FULL_LOAD_RPM, FULL_LOAD_NM, left=FULL_LOAD_NM[0], right=0.0)


def engine_brake_torque_nm(rpm: np.ndarray) -> np.ndarray:
    return np.interp(rpm, ENGINE_BRAKE_RPM, ENGINE_BRAKE_NM)


def _grid(spec: tuple[float, float, float]) -> np.ndarray:
    lo, hi, step = spec
    return lo + step * np.arange(int(round((hi - lo) / step)) + 1)


@dataclass(frozen=True)
class EngineTables:
    """Uniform-grid tables as flat Python lists for scalar lookups on the hot path."""

    rpm0: float
    rpm_step: float
    n_rpm: int
    nm0: float
    nm_step: float
    n_nm: int
    fuel: list[float]  # row-major [rpm][torque], g/s, scaled to MAX_FUEL_GPS
    full_load: list[float]  # per rpm grid point, N*m
    engine_brake: list[float]  # per rpm grid point, N*m (negative)
    fuel_scale: float  # factor applied to the Willans model to reach MAX_FUEL_GPS
    rated_power_w: float


@lru_cache(maxsize=1)
def engine_tables() -> EngineTables:
    rpm, nm = _grid(RPM_GRID), _grid(NM_GRID)
    raw = willans_fuel_gps(rpm[:, None], nm[None, :])
    fl_rpm = np.linspace(IDLE_RPM, HIGH_IDLE_RPM, 400)
    peak_raw = float(np.max(willans_fuel_gps(fl_rpm, full_load_torque_nm(fl_rpm))))
    scale = MAX_FUEL_GPS / peak_raw
    return EngineTables(
        rpm0=float(rpm[0]), rpm_step=RPM_GRID[2], n_rpm=len(rpm), nm0=float(nm[0]), nm_step=NM_GRID[2], n_nm=len(nm),
        fuel=(raw * scale).ravel().tolist(), full_load=full_load_torque_nm(rpm).tolist(),
        engine_brake=engine_brake_torque_nm(rpm).tolist(), fuel_scale=scale,
        rated_power_w=float(np.max(full_load_torque_nm(fl_rpm) * fl_rpm * RPM_TO_RADPS)))


def fuel_rate_gps(tab: EngineTables, rpm: float, torque_nm: float) -> float:
    """Bilinear interpolation of the fuel-rate table (scalar; clamped to the grid)."""
    x = (rpm - tab.rpm0) / tab.rpm_step
    y = (torque_nm - tab.nm0) / tab.nm_step
    x = 0.0 if x < 0.0 else (tab.n_rpm - 1.000001 if x > tab.n_rpm - 1.000001 else x)
    y = 0.0 if y < 0.0 else (tab.n_nm - 1.000001 if y > tab.n_nm - 1.000001 else y)
    i, j = int(x), int(y)
    fx, fy = x - i, y - j
    f = tab.fuel
    k = i * tab.n_nm + j
    lo = f[k] + (f[k + 1] - f[k]) * fy
    hi = f[k + tab.n_nm] + (f[k + tab.n_nm + 1] - f[k + tab.n_nm]) * fy
    return lo + (hi - lo) * fx


def rpm_curve(tab: EngineTables, values: list[float], rpm: float) -> float:
    """Linear interpolation of a per-rpm-grid curve (full-load or engine-brake torque)."""
    x = (rpm - tab.rpm0) / tab.rpm_step
    x = 0.0 if x < 0.0 else (tab.n_rpm - 1.000001 if x > tab.n_rpm - 1.000001 else x)
    i = int(x)
    return values[i] + (values[i + 1] - values[i]) * (x - i)


def bsfc_g_per_kwh(tab: EngineTables, rpm: float, torque_nm: float) -> float:
    """Brake-specific fuel consumption from the table (for docs and tests)."""
    power_kw = torque_nm * rpm * RPM_TO_RADPS / 1000.0
    return fuel_rate_gps(tab, rpm, torque_nm) * 3600.0 / power_kw if power_kw > 0 else math.inf
