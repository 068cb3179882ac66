"""Contact material (seed section 3.1, Table I) and the out-of-plane thickness convention.

Units in 2D
-----------
Table I gives stiffnesses in N/m/m and dashpots in N s/m/m: force per unit out-of-plane
length per unit displacement (or velocity). dem-lab simulates a slab of discs of explicit
out-of-plane thickness ``t`` (m). Inside the kernels every force is the force on that slab
(N), so

* contact stiffness  k = k_TableI * t        (N/m)
* contact dashpot    eta = eta_TableI * t    (N s/m)
* disc mass          m = rho * pi * r**2 * t  (kg)
* stress             sigma = F / (L * t)      (Pa), L the current wall length.

The adhesive force ``P_s`` (N) is a force per contact on the slab, as in the paper.

The default thickness ``t = pi * R_m`` with ``R_m = 3.5 mm`` (11.0 mm) is chosen so that the
2D mean-field bonding stress ``Z P_s / (2 pi R_m t (1 + e))`` equals the paper's Eq. 4,
``sigma_s = 2 P_s / (pi**2 R_m**2 (1 + e))``, at a coordination number ``Z = 4``. With it the
paper's ``P_s = 5, 10, 20 N`` act on the same scale as ``sigma_s = 65, 130, 260 kPa``
(see ``dem_lab.cell.suction``) and therefore matter at the paper's stress levels.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import ClassVar

import numpy as np

from .. import bounds
from .contact_law import PairLaw
from .walls import WallLaw

#: Mean particle radius R_m (m) that reproduces the paper's P_s -> sigma_s numbers (Eq. 4):
#: the arithmetic mean of the two disc radii, (2.5 mm + 4.5 mm) / 2.
PAPER_R_M = 3.5e-3

#: Default out-of-plane thickness (m): pi * R_m, see the module docstring.
DEFAULT_THICKNESS = math.pi * PAPER_R_M


@dataclass(frozen=True)
class Material:
    """Linear spring-dashpot contact material, values per unit out-of-plane length.

    Defaults are the seed's Table I. ``*_pp`` are particle-particle values, ``*_pw``
    particle-platen (wall) values. Stiffness in N/m/m, dashpot in N s/m/m, friction angle in
    degrees, density in kg/m^3, thickness in m.

    ``phi_lateral_deg`` is the friction of the two lateral walls. Table I's platen friction
    (16 deg) applies to the loading platens (top, bottom); the lateral walls stand in for the
    membrane of a biaxial apparatus and are frictionless by default. With 16 deg lateral friction
    the walls carry part of the axial load (measured: top and bottom wall loads 126 N and 378 N
    at p = 196 kPa on 800 discs) and the wall stress is no longer the specimen's stress.

    ``capillary_range`` (m) is the rupture rule of the adhesion ``P_s`` (a model option,
    ``contact_law`` and docs/physics.md): 0 (default, the seed's rule) - adhesion only while discs
    overlap; ``c > 0`` - a capillary bridge also pulls with ``P_s`` across a surface gap below
    ``c`` (Lian, Thornton & Adams 1993; Willett et al. 2000). At most half the smallest radius
    (``bounds.CAPILLARY_RANGE_M``, and ``Simulation`` checks its own radii).
    """

    kn_pp: float = 9.0e9
    ks_pp: float = 3.0e8
    etan_pp: float = 7.9e4
    etas_pp: float = 1.4e4
    phi_pp_deg: float = 16.0
    kn_pw: float = 1.8e10
    ks_pw: float = 6.0e8
    etan_pw: float = 1.1e5
    etas_pw: float = 2.0e4
    phi_pw_deg: float = 16.0
    phi_lateral_deg: float = 0.0
    density: float = 2700.0
    thickness: float = DEFAULT_THICKNESS
    capillary_range: float = 0.0

    #: bound of each field (docs/limits.md), read by the programme checker too
    BOUNDS: ClassVar[dict[str, bounds.Bound]] = {
        **{f"{k}_{side}": b for side in ("pp", "pw")
           for k, b in (("kn", bounds.NORMAL_STIFFNESS), ("ks", bounds.SHEAR_STIFFNESS), ("etan", bounds.DAMPING),
                        ("etas", bounds.DAMPING))},
        **{f"phi_{k}_deg": bounds.FRICTION_DEG for k in ("pp", "pw", "lateral")},
        "density": bounds.DENSITY, "thickness": bounds.THICKNESS_M, "capillary_range": bounds.CAPILLARY_RANGE_M,
    }
    #: fields that files written before them lack, with the value that gives those files' behaviour
    ADDED_FIELDS: ClassVar[dict[str, float]] = {"capillary_range": 0.0}

    def __post_init__(self):
        for name, bound in self.BOUNDS.items():
            bound.check(f"Material.{name}", getattr(self, name))

    @property
    def mu_pp(self) -> float:
        """Particle-particle friction coefficient tan(phi_mu)."""
        return math.tan(math.radians(self.phi_pp_deg))

    @property
    def mu_lateral(self) -> float:
        """Lateral wall friction coefficient tan(phi_lateral)."""
        return math.tan(math.radians(self.phi_lateral_deg))

    @property
    def mu_pw(self) -> float:
        """Particle-platen friction coefficient tan(phi'_mu)."""
        return math.tan(math.radians(self.phi_pw_deg))

    def pair_law(self, p_s: float = 0.0) -> PairLaw:
        """The particle-particle contact law of the kernels (``contact_law.PairLaw``) with the adhesive
        force ``p_s`` (N): Table I's values times the thickness ``t`` (N/m, N s/m), ``mu_pp`` and
        ``capillary_range`` (m). The one place a pair law is built.

        The last one is kept (every kernel call asks for it, and ``P_s`` changes only between stages).
        """
        cached = self.__dict__.get("_pair_law")
        if cached is None or cached.p_s != p_s:
            t = self.thickness
            cached = PairLaw(kn=self.kn_pp * t, ks=self.ks_pp * t, etan=self.etan_pp * t, etas=self.etas_pp * t,
                             mu=self.mu_pp, p_s=float(p_s), capillary_range=float(self.capillary_range))
            object.__setattr__(self, "_pair_law", cached)  # frozen dataclass: a private cache
        return cached

    def wall_law(self) -> WallLaw:
        """The particle-platen contact law of the kernels (``walls.WallLaw``): Table I's platen values times
        the thickness ``t`` and the friction coefficient of each wall ``[left, right, bottom, top]``.

        Computed once per (frozen) material and shared: every kernel call asks for it, so do not modify
        its ``mu`` array.
        """
        cached = self.__dict__.get("_wall_law")
        if cached is None:
            t = self.thickness
            cached = WallLaw(kn=self.kn_pw * t, ks=self.ks_pw * t, etan=self.etan_pw * t, etas=self.etas_pw * t,
                             mu=np.array([self.mu_lateral, self.mu_lateral, self.mu_pw, self.mu_pw]))
            object.__setattr__(self, "_wall_law", cached)  # frozen dataclass: a private cache
        return cached

    def to_attrs(self, prefix: str = "material_") -> dict:
        """Flat attribute dict (for netCDF ``attrs``)."""
        return {prefix + k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_attrs(cls, attrs: dict, prefix: str = "material_") -> Material:
        """Inverse of :meth:`to_attrs`; a field of ``ADDED_FIELDS`` missing from ``attrs`` (an older
        file) takes its value there."""
        names = [f.name for f in fields(cls)]
        return cls(**{k: float(attrs[prefix + k] if prefix + k in attrs or k not in cls.ADDED_FIELDS
                               else cls.ADDED_FIELDS[k]) for k in names})
