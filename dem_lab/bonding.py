"""Seed Eq. 4: the bonding stress of an interparticle adhesive force, and its inverse.

    sigma_s = 2 P_s / (pi^2 R_m^2 (1 + e))

with ``P_s`` the adhesive force per contact (N), ``R_m`` the mean particle radius (m) and ``e``
the void ratio. The cell maps suction to ``P_s`` through it (``cell.suction``); the reports
compare the specimens' 2D bonding stress with it (``reports.claims``). It lives outside
``cell`` so that the reports, which never import the simulation, use the same formula.
"""

from __future__ import annotations

import math


def bonding_stress(p_s: float, r_m: float, e: float) -> float:
    """Seed Eq. 4: bonding stress (kPa) of an adhesive force ``p_s`` (N); ``r_m`` in m."""
    return 2.0 * p_s / (math.pi**2 * r_m**2 * (1.0 + e)) / 1e3


def adhesive_force(sigma_s_kpa: float, r_m: float, e: float) -> float:
    """Seed Eq. 4 inverted: the adhesive force (N) that gives bonding stress ``sigma_s`` (kPa)."""
    return sigma_s_kpa * 1e3 * math.pi**2 * r_m**2 * (1.0 + e) / 2.0
