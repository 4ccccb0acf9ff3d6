"""The driver: Intelligent Driver Model (Treiber, Hennecke & Helbing 2000) behind a lead vehicle."""
from __future__ import annotations

import math

MIN_DEMAND_MPS2 = -6.0  # the driver's demand saturates here (a full brake pedal)
MIN_GAP_M = 0.1  # guards the (s*/s)^2 term; a gap <= 0 is a collision and ends the episode


def idm_accel(v: float, v_lead: float, gap: float, a_max: float, b: float, delta: float, v0: float,
              headway: float, s0: float) -> float:
    """IDM desired acceleration: a[1 - (v/v0)^delta - (s*/s)^2], s* = s0 + max(0, vT + v dv / (2 sqrt(ab)))."""
    s_star = s0 + max(0.0, v * headway + v * (v - v_lead) / (2.0 * math.sqrt(a_max * b)))
    s = gap if gap > MIN_GAP_M else MIN_GAP_M
    acc = a_max * (1.0 - (v / v0) ** delta - (s_star / s) ** 2)
    return acc if acc > MIN_DEMAND_MPS2 else MIN_DEMAND_MPS2


def equilibrium_gap(v: float, v0: float, delta: float, headway: float, s0: float) -> float:
    """The gap at which IDM holds speed v behind a lead at the same speed (capped at 4x s*)."""
    free = 1.0 - min((v / v0) ** delta, 15.0 / 16.0)
    return (s0 + v * headway) / math.sqrt(free)
