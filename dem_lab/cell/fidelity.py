"""Fidelity settings of a virtual cell: time step, damping, loading rate, tolerances, output.

Every knob that trades speed against error lives here, so a result file's attrs say exactly how
it was computed. ``Fidelity.paper()`` is the seed's setting (Table I ``dt = 2e-7 s``, contact
dashpots only); ``Fidelity.quick()`` is the default of the quick programme. The speed-error
benchmark (``dem-lab bench speed-error``) measures what each choice costs and how far it moves
the results; the presets are chosen from it (docs/fidelity.md).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import ClassVar

from .. import bounds


@dataclass(frozen=True)
class Fidelity:
    """Numerical settings of a :class:`~dem_lab.cell.TriaxialCell`.

    dt : time step (s); ``None`` means ``dt_fraction`` x the critical step.
    dt_fraction : fraction of :func:`~dem_lab.core.critical_time_step` used when ``dt`` is None.
    local_damping : Cundall non-viscous damping ``alpha`` in [0, 1) (0 = the paper's model).
    mass_scale : density scaling (>= 1); quasi-static only, keeps the inertial number honest.
    inertial_number : loading-rate cap: walls never strain faster than
        ``I d_mean^-1 sqrt(p / rho)`` (GDR MiDi 2004); shear runs at this rate.
    stress_tol : relative stress error accepted as "at target" (1 = 100 %).
    unbalanced_tol : unbalanced force ratio (mean |net force| / mean contact force) at equilibrium.
    servo_gain : proportional gain of the stress servo (``dem_lab.cell.servo``).
    servo_integral_gain : integral gain of the stress servo (per update).
    servo_interval : DEM steps between servo updates (walls move at constant speed in between).
    record_interval : DEM steps between records inside a stage (a record also closes each stage).
    max_stage_steps : step cap of one stage (or one wetting increment); beyond it the stage fails.
    wet_increments : number of equal decrements in which ``wet()`` releases ``P_s`` (or suction).
    n_angle_bins : orientation bins of the contact-normal and rho histograms over [0, 180) deg.
    """

    dt: float | None = None
    dt_fraction: float = 0.3
    local_damping: float = 0.0
    mass_scale: float = 1.0
    inertial_number: float = 1e-3
    stress_tol: float = 0.01
    unbalanced_tol: float = 0.01
    servo_gain: float = 1.0
    servo_integral_gain: float = 0.3
    servo_interval: int = 20
    record_interval: int = 5000
    max_stage_steps: int = 3_000_000
    wet_increments: int = 10
    n_angle_bins: int = 18

    #: bound of each field (docs/limits.md), read by the programme checker too; ``dt`` may also be None
    BOUNDS: ClassVar[dict[str, bounds.Bound]] = {
        "dt": bounds.DT_S, "dt_fraction": bounds.DT_FRACTION, "local_damping": bounds.LOCAL_DAMPING,
        "mass_scale": bounds.MASS_SCALE, "inertial_number": bounds.INERTIAL_NUMBER, "stress_tol": bounds.STRESS_TOL,
        "unbalanced_tol": bounds.UNBALANCED_TOL, "servo_gain": bounds.SERVO_GAIN,
        "servo_integral_gain": bounds.SERVO_INTEGRAL_GAIN, "servo_interval": bounds.STEPS,
        "record_interval": bounds.STEPS, "max_stage_steps": bounds.STEPS, "wet_increments": bounds.WET_INCREMENTS,
        "n_angle_bins": bounds.ANGLE_BINS,
    }

    def __post_init__(self):
        for name, bound in self.BOUNDS.items():
            value = getattr(self, name)
            if not (name == "dt" and value is None):
                bound.check(f"Fidelity.{name}", value)

    @classmethod
    def paper(cls, **changes) -> Fidelity:
        """The seed's numerics (Table I: dt = 2e-7 s, contact dashpots only: no local damping, no
        mass scaling), loading at inertial number 1e-3 (GDR MiDi 2004), equilibrium at 1 % stress
        and 0.005 unbalanced force, 10 wetting increments. Against the converged reference of
        ``dem-lab bench speed-error`` (800 discs, three specimens): e within 0.006, collapse de
        within 0.008, 4x less CPU time (docs/fidelity.md)."""
        return replace(cls(dt=2e-7, inertial_number=1e-3, stress_tol=0.01, unbalanced_tol=0.005), **changes)

    @classmethod
    def quick(cls, **changes) -> Fidelity:
        """2.3x less CPU time than ``paper()`` with its errors at paper's noise floor (800 discs,
        three specimens: e within 0.0007, collapse de within 0.0066 of paper, where paper with dt
        x 0.999 moves them by 0.0018 and 0.0061; docs/fidelity.md). Each value is from the
        speed-error table: dt 0.32 of the critical step (below the dense-network limit 0.33 of
        ``TriaxialCell``), density x 2 (``mass_scale``; the inertial-number cap uses the scaled
        density; 4 raises the shear peak), inertial number 2e-3 (5e-3 breaks the constant-p
        shear), equilibrium at 1 % stress and 0.005 unbalanced force (0.01 lets a bonded specimen
        stop before it yields at 196 kPa), 5 wetting increments (1 collapses more), no local
        damping (it buys at most 1.15x)."""
        return replace(cls(dt_fraction=0.32, local_damping=0.0, mass_scale=2.0, inertial_number=2e-3,
                           stress_tol=0.01, unbalanced_tol=0.005, record_interval=2000, wet_increments=5),
                       **changes)

    def to_attrs(self, prefix: str = "cell_") -> dict:
        return {prefix + k: (float("nan") if v is None else v) for k, v in asdict(self).items()}

    @classmethod
    def from_attrs(cls, attrs: dict, prefix: str = "cell_") -> Fidelity:
        kw = {}
        for f in fields(cls):
            name = f.name
            v = attrs[prefix + name]
            v = v.item() if hasattr(v, "item") else v
            if name == "dt":
                v = None if (v is None or math.isnan(v)) else float(v)
            elif f.type == "int":
                v = int(v)
            else:
                v = float(v)
            kw[name] = v
        return cls(**kw)
