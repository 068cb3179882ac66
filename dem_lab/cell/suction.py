"""Suction -> suction stress -> interparticle adhesive force.

Seed section 2: the adhesive force ``P_s`` induces a bonding stress (Eq. 4)

    sigma_s = 2 P_s / (pi^2 R_m^2 (1 + e)),

taken equal to the suction stress ``sigma_0(s)`` of unsaturated soil, which has a hyperbolic
relation with suction ``s`` (seed ref. [11], Sun et al.). The seed gives no formula; dem-lab
uses the two-parameter hyperbola (our choice, documented in docs/physics.md)

    sigma_0(s) = s / (a + b s),     initial slope 1/a, asymptote 1/b (kPa).

Defaults ``a = 1`` and ``b = 0.008582 1/kPa`` (asymptote 116.5 kPa) make the Kaolin tests'
suction ``s = 147 kPa`` map to ``sigma_0 = 65 kPa``, the paper's ``P_s = 5 N`` at
``R_m = 3.5 mm``, ``e = 0.262``; the initial slope 1 means ``sigma_0 ~ s`` near saturation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .. import bounds
from ..bonding import adhesive_force, bonding_stress

__all__ = ["SuctionModel", "adhesive_force", "bonding_stress"]


@dataclass(frozen=True)
class SuctionModel:
    """Hyperbolic suction stress ``sigma_0(s) = s / (a + b s)``; ``a`` (-), ``b`` (1/kPa)."""

    a: float = 1.0
    b: float = 0.008582

    def __post_init__(self):
        bounds.SUCTION_A.check("suction model a", self.a)
        bounds.SUCTION_B_PER_KPA.check("suction model b", self.b)

    def suction_stress(self, s_kpa: float) -> float:
        """``sigma_0`` (kPa) at suction ``s`` (kPa)."""
        if not (math.isfinite(s_kpa) and s_kpa >= 0):
            raise ValueError(f"suction = {s_kpa!r} kPa: must be finite and >= 0")
        return s_kpa / (self.a + self.b * s_kpa)

    def adhesive_force(self, s_kpa: float, r_m: float, e: float) -> float:
        """``P_s`` (N) for suction ``s`` (kPa), mean radius ``r_m`` (m) and void ratio ``e``."""
        return adhesive_force(self.suction_stress(s_kpa), r_m, e)
