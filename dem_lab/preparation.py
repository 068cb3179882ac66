"""Specimen preparation: how the assembly is made before the test (docs/physics.md, "Preparation").

The seed says only that its discs were "generated randomly" at e0 = 0.262. Three preparations:

* ``random`` (the default): the random, not yet loaded assembly of ``Specimen.generate`` (section 3.2
  as the lab reads it); below jamming at e0 = 0.262, so a saturated specimen jams at its first load.
* ``friction``: friction-compacted to ``e0``, as Yade's triaxial examples make loose specimens (a
  loose cloud compacted with a raised particle friction, which then goes back to its test value;
  Yade's ``TriaxialTest`` / ``triax-tutorial``, "compFricDegree"). A random assembly is generated at
  the looser ``e_loose`` and compacted isotropically at a constant strain rate with the compaction
  friction (36 deg by default), the cell's shape then held fixed while the discs come to rest. The
  specimen keeps only positions and radii: the test's cell gives the friction back its Table I value
  (16 deg). Below the jamming void ratio of the compaction friction the compaction builds up stress;
  it stops with a clear error if the stress passes ``p_max`` before ``e0`` is reached.
* ``moist``: the same compaction with adhesion ``P_s`` between the discs (as a compacted soil is made
  moist: capillary bonds hold an open structure), Table I friction by default; the adhesion is
  released with the compaction (the test sets its own ``P_s``). No stress guard there (``compact``).

The compaction runs in a ``TriaxialCell`` at ``Fidelity.quick()`` numerics; its strain rate is the
inertial number ``I`` at ``p_ref`` (``eps_dot = I sqrt(p_ref / rho) / d_mean``, GDR MiDi 2004).
"""

from __future__ import annotations

import math
import time

from . import bounds
from .cell.servo import RunningMean
from .core import Material

PREPARATIONS = ("random", "friction", "moist")
PROTOCOL = "compacted-v1"
COMPACTION_FRICTION_DEG = 36.0   # deg, friction-compaction default (Yade's triaxial examples)
MOIST_P_S_N = 20.0               # N, moist-compaction adhesion default (the seed's largest P_s)
LOOSE_MARGIN = 0.08              # e_loose = e0 + this by default
COMPACTION_I = 1e-3              # inertial number of the compaction at P_REF_KPA
P_REF_KPA = 1.0
P_MAX_KPA = 50.0                 # stop with an error if compaction stress passes this before e0
CHUNK = 200                      # DEM steps between checks of the void ratio
REST_STEPS = 20_000              # step cap of the hold at fixed shape


def check_preparation(name: str, value) -> str:
    """``value`` if it is one of :data:`PREPARATIONS`, else :class:`~dem_lab.bounds.InputError` naming ``name``."""
    if value not in PREPARATIONS:
        raise bounds.InputError(f"{name} = {value!r}: must be one of {', '.join(map(repr, PREPARATIONS))}")
    return value


def compaction_settings(preparation: str, friction_deg=None, p_s=None) -> tuple[float, float]:
    """``(friction_deg, P_s N)`` of a compaction, with the defaults of the module docstring."""
    check_preparation("preparation", preparation)
    if preparation == "random":
        raise ValueError("preparation = 'random' has no compaction")
    table_friction = Material().phi_pp_deg
    if friction_deg is None:
        friction_deg = COMPACTION_FRICTION_DEG if preparation == "friction" else table_friction
    if p_s is None:
        p_s = 0.0 if preparation == "friction" else MOIST_P_S_N
    friction_deg = Material.BOUNDS["phi_pp_deg"].check("compaction_friction_deg", friction_deg)
    p_s = bounds.P_S_N.check("compaction_P_s", p_s)
    if preparation == "moist" and p_s <= 0.0:
        raise bounds.InputError(f"compaction_P_s = {p_s!r} N: a moist compaction needs adhesion > 0")
    return float(friction_deg), float(p_s)


def compact(loose, e0: float, friction_deg: float, p_s: float = 0.0, inertial_number: float = COMPACTION_I,
            p_max: float | None = None):
    """Compact the specimen ``loose`` to void ratio ``e0`` (module docstring); returns a new
    :class:`~dem_lab.specimen.Specimen` of the same boundary, its ``info`` saying how it was made.

    ``p_max`` (kPa, default ``P_MAX_KPA`` without adhesion, none with it: the collisions of discs pulled
    together by ``P_s`` give contact-stress readings of tens of kPa in a cloud that carries no load)."""
    if p_max is None:
        p_max = P_MAX_KPA if p_s == 0.0 else math.inf
    from .cell import Fidelity, TriaxialCell
    from .specimen import Specimen

    e0 = bounds.E0.check("e0", e0)
    if e0 >= loose.void_ratio:
        raise bounds.InputError(f"e0 = {e0:g}: compaction needs a target below the loose specimen's e = "
                         f"{loose.void_ratio:.4g}")
    t0 = time.perf_counter()
    cell = TriaxialCell(loose, material=Material(phi_pp_deg=friction_deg), fidelity=Fidelity.quick(),
                        progress=False)
    sim, measure = cell.sim, cell.measure
    sim.p_s = p_s
    rate = cell.constant_rate(P_REF_KPA, inertial_number)
    window = RunningMean(5)   # the compaction stress averaged over 5 checks
    steps = 0
    while measure.void_ratio() > e0:
        # the last chunk is cut so the area lands on e0 (to within one step's strain)
        left = math.log((1.0 + measure.void_ratio()) / (1.0 + e0)) / (2.0 * rate * sim.dt)
        cell.servo.strain_isotropic(sim, rate)
        chunk = max(1, min(CHUNK, math.ceil(left)))
        sim.run(chunk)
        steps += chunk
        p_now = window.add(0.5 * sum(measure.servo_stresses()))
        if p_now > p_max:
            raise RuntimeError(f"compaction to e0 = {e0:g} with friction {friction_deg:g} deg, P_s = {p_s:g} N "
                               f"carries p = {p_now:.4g} kPa > {p_max:g} kPa at e = "
                               f"{measure.void_ratio():.4f}: e0 is below what it reaches; raise the friction or e0")
    cell.servo.stop(sim)
    rest = 0
    while rest < REST_STEPS and measure.unbalanced() > cell.fidelity.unbalanced_tol:
        sim.run(CHUNK)
        rest += CHUNK
    s1, s3 = measure.servo_stresses()
    spec = loose.bounded_by.specimen_of(Specimen, sim)
    spec.info = {
        **loose.info, "protocol": PROTOCOL, "generated_protocol": loose.info.get("protocol", ""),
        "e_loose": float(loose.void_ratio), "e0_target": float(e0), "compaction_friction_deg": float(friction_deg),
        "compaction_P_s": float(p_s), "compaction_inertial_number": float(inertial_number),
        "compaction_steps": int(steps), "rest_steps": int(rest), "rest_unbalanced": float(measure.unbalanced()),
        "compaction_p_kPa": float(0.5 * (s1 + s3)),
        "generation_seconds": float(loose.info.get("generation_seconds", 0.0)) + time.perf_counter() - t0,
        "void_ratio": float(spec.void_ratio), "coordination": float(spec.coordination()),
    }
    return spec


def prepared(n: int, seed: int, e0: float, boundary: str, preparation: str, friction_deg=None, p_s=None,
             e_loose: float | None = None):
    """The specimen of ``preparation`` (module docstring), generated (no cache: ``Specimen.paper`` caches)."""
    from .specimen import Specimen

    check_preparation("preparation", preparation)
    if preparation == "random":
        return Specimen.generate(n=n, seed=seed, e0=e0, boundary=boundary)
    friction_deg, p_s = compaction_settings(preparation, friction_deg, p_s)
    e_loose = e0 + LOOSE_MARGIN if e_loose is None else bounds.E0.check("e_loose", e_loose)
    loose = Specimen.generate(n=n, seed=seed, e0=e_loose, boundary=boundary)
    spec = compact(loose, e0, friction_deg, p_s)
    spec.info["preparation"] = preparation
    return spec


def library_name(n: int, seed: int, e0: float, boundary: str, preparation: str, friction_deg, p_s) -> str:
    """File name of a compacted specimen in the library (the random ones keep their names)."""
    return (f"paper_{PROTOCOL}_{preparation}_{boundary}_n{int(n)}_e{e0:.4f}_phi{friction_deg:g}_ps{p_s:g}"
            f"_seed{int(seed)}.nc")


