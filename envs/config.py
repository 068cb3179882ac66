"""Keywords of the wetting-path environment, validated once at construction.

Every number has its unit in the name or the comment: net stresses and suction in kPa, strains
dimensionless (compression positive), forces in N. The DEM fidelity knobs (specimen size ``n``,
equilibrium tolerances, DEM step cap per env step) build the cell's
:class:`~dem_lab.cell.Fidelity` from :data:`FAST`, a loosened ``Fidelity.quick()``
(docs/benchmarks.md, "Environment", says what it costs).
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

from .. import boundary as boundaries
from .. import bounds
from ..cell import Fidelity

#: Default numerics of the env: ``Fidelity.quick()`` with a 5 % stress tolerance, a 2 % unbalanced
#: force ratio, walls allowed to strain up to inertial number 5e-3 and density x 8 (quasi-static
#: mass scaling: the inertial-number cap uses the scaled density; x 10 stays within the specimen
#: noise in the speed-error table, docs/fidelity.md; per-seed collapse in docs/envs.md). No local
#: damping (the seed's contact dashpots only): Cundall damping changes how far a collapsing
#: structure falls (docs/envs.md).
FAST = Fidelity.quick(stress_tol=0.05, unbalanced_tol=0.02, inertial_number=5e-3, mass_scale=8.0,
                      record_interval=20_000)

ACTION_MODES = ("sigma", "pq")
RESET_OPTIONS = ("sigma1", "sigma3", "p", "suction", "n", "specimen_seed")


def reset_options(options) -> dict:
    """``options`` of a ``reset`` as a new dict (None: empty); anything but a mapping is a ValueError."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise ValueError(f"reset options = {options!r}: must be a dict (keys {', '.join(RESET_OPTIONS)}) or None")
    return dict(options)


def _sequence(value) -> tuple | None:
    """``value`` as a tuple when it is a collection of items (a list, tuple, range, 1-D array, ...), else
    None (a string, a mapping, a scalar)."""
    if isinstance(value, (str, bytes, Mapping)) or getattr(value, "ndim", 1) != 1:
        return None
    try:
        return tuple(value)
    except TypeError:
        return None


BOUNDARIES = ("periodic", "walls")


def _within(name, value, lo, hi, unit="kPa", lo_open=False):
    """``value`` checked against a range set by other keywords (``bounds.Bound``, docs/limits.md)."""
    return bounds.Bound(lo, hi, unit, lo_open=lo_open).check(name, value)


@dataclass(frozen=True)
class EnvConfig:
    """All keywords of ``WettingPathEnv`` (see its docstring for the meaning of each)."""

    task: str = "min_collapse"
    action_mode: str = "sigma"
    boundary: str = "periodic"                # "periodic" (a periodic cell, docs/envs.md) or "walls"
    n: int = 100                              # discs per specimen (docs/envs.md: why 100 periodic)
    specimen_seeds: tuple = tuple(range(8))   # library seeds drawn from at reset (any seeds >= 0 work)
    initial_sigma1: float = 20.0              # kPa
    initial_sigma3: float = 20.0              # kPa
    initial_suction: float = 147.0            # kPa (the Kaolin tests' suction, P_s ~ 5 N; seed section 4.1)
    max_dsigma: float = 25.0                  # kPa per step: d sigma1, d sigma3 (or d p, d q)
    max_dsuction: float = 30.0                # kPa per step
    stress_min: float = 5.0                   # kPa, commanded net stresses are kept in [stress_min, stress_max]
    stress_max: float = 400.0                 # kPa
    suction_max: float = 300.0                # kPa
    suction_zero_tol: float = 1.0             # kPa: a commanded suction below this is full wetting (s = 0)
    failure_ratio: float = 3.0                # principal stress ratio at which the specimen has failed
    strain_limit: float = 0.15                # |eps1| or |eps3| beyond which the test is stopped
    stress_tol: float | None = None           # relative; None: FAST's 0.05
    unbalanced_tol: float | None = None       # None: FAST's 0.02
    max_dem_steps: int = 150_000              # DEM steps per env step (the cell's stage cap; docs/envs.md)
    reset_max_dem_steps: int = 300_000        # DEM step cap of the stages that build the initial state
    fidelity: Fidelity | None = None          # base numerics (default FAST); the knobs above override it
    goal_sigma1: float | None = None          # kPa; None: the task's default
    goal_sigma3: float | None = None          # kPa
    goal_e: float | None = None               # void ratio (target_void_ratio only)
    goal_tol: float = 0.05                    # relative stress tolerance of "at the goal stress"
    e_tol: float = 0.002                      # void ratio tolerance of target_void_ratio
    render_px: tuple = field(default=(240, 400))  # (width, height) of rgb_array frames

    def __post_init__(self):
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode = {self.action_mode!r}: must be one of {ACTION_MODES}")
        if self.boundary not in BOUNDARIES:
            raise ValueError(f"boundary = {self.boundary!r}: must be one of {BOUNDARIES}")
        self.disc_bound.check("n", self.n)
        seeds = _sequence(self.specimen_seeds)
        if not seeds:
            raise bounds.BoundsError(f"specimen_seeds = {self.specimen_seeds!r}: must be a non-empty sequence of "
                                     "integers >= 0")
        object.__setattr__(self, "specimen_seeds", tuple(bounds.SEED.check(f"specimen_seeds[{k}]", s) for k, s in
                                                        enumerate(seeds)))
        bounds.ENV_STRESS_KPA.check("stress_min", self.stress_min)
        bounds.ENV_STRESS_KPA.check("stress_max", self.stress_max)
        _within("stress_max", self.stress_max, self.stress_min, bounds.ENV_STRESS_KPA.hi)
        for name in ("initial_sigma1", "initial_sigma3"):
            _within(name, getattr(self, name), self.stress_min, self.stress_max)
        bounds.ENV_SUCTION_KPA.check("suction_max", self.suction_max)
        _within("initial_suction", self.initial_suction, 0.0, self.suction_max)
        _within("max_dsigma", self.max_dsigma, 0.0, self.stress_max, lo_open=True)
        _within("max_dsuction", self.max_dsuction, 0.0, self.suction_max, lo_open=True)
        _within("suction_zero_tol", self.suction_zero_tol, 0.0, self.suction_max)
        bounds.FAILURE_RATIO.check("failure_ratio", self.failure_ratio)
        bounds.ENV_STRAIN_LIMIT.check("strain_limit", self.strain_limit)
        bounds.STEPS.check("max_dem_steps", self.max_dem_steps)
        bounds.STEPS.check("reset_max_dem_steps", self.reset_max_dem_steps)
        if self.stress_tol is not None:
            bounds.STRESS_TOL.check("stress_tol", self.stress_tol)
        if self.unbalanced_tol is not None:
            bounds.UNBALANCED_TOL.check("unbalanced_tol", self.unbalanced_tol)
        if self.fidelity is not None and not isinstance(self.fidelity, Fidelity):
            raise ValueError(f"fidelity = {self.fidelity!r}: must be a dem_lab.Fidelity or None")
        bounds.GOAL_TOL.check("goal_tol", self.goal_tol)
        bounds.E_TOL.check("e_tol", self.e_tol)
        px = _sequence(self.render_px)
        if px is None or len(px) != 2:
            raise bounds.BoundsError(f"render_px = {self.render_px!r}: must be (width, height) in pixels, each "
                                     f"{bounds.RENDER_PX.range_text()}")
        object.__setattr__(self, "render_px", tuple(bounds.RENDER_PX.check(f"render_px[{k}]", v) for k, v in
                                                   enumerate(px)))

    @property
    def n_range(self) -> tuple[int, int]:
        """The disc counts a specimen of this boundary may have."""
        return self.disc_bound.lo, self.disc_bound.hi

    @property
    def disc_bound(self) -> bounds.Bound:
        """The bound of ``n`` for this boundary (its ``env_discs``: ``bounds.ENV_PERIODIC_DISCS`` or
        ``ENV_DISCS``)."""
        return boundaries.named("boundary", self.boundary).env_discs

    @classmethod
    def from_keywords(cls, kwargs: dict) -> EnvConfig:
        """``EnvConfig(**kwargs)``; an unknown (say misspelt) keyword is a ``ValueError`` naming it."""
        known = list(cls.__dataclass_fields__)
        for name in kwargs:
            if name not in known:
                close = difflib.get_close_matches(name, known, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ValueError(f"{name} = {kwargs[name]!r}: unknown keyword{hint}; allowed: {', '.join(known)}")
        return cls(**kwargs)

    def cell_fidelity(self, reset: bool = False) -> Fidelity:
        """The cell's numerics: the base preset with this env's tolerances and step cap."""
        changes = {"max_stage_steps": self.reset_max_dem_steps if reset else self.max_dem_steps}
        if self.stress_tol is not None:
            changes["stress_tol"] = self.stress_tol
        if self.unbalanced_tol is not None:
            changes["unbalanced_tol"] = self.unbalanced_tol
        return replace(self.fidelity or FAST, **changes)

    def initial_state(self, options: dict | None) -> dict:
        """The starting stress, suction and specimen size of one reset (options override keywords)."""
        opts = reset_options(options)
        unknown = sorted(set(opts) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"reset options {unknown}: unknown; allowed are {RESET_OPTIONS}")
        if "p" in opts and ("sigma1" in opts or "sigma3" in opts):
            raise ValueError(f"reset options p = {opts['p']!r} and sigma1/sigma3: give one or the other")
        if "p" in opts:
            opts["sigma1"] = opts["sigma3"] = opts.pop("p")
        state = {
            "sigma1": _within("reset option sigma1", opts.get("sigma1", self.initial_sigma1), self.stress_min,
                              self.stress_max),
            "sigma3": _within("reset option sigma3", opts.get("sigma3", self.initial_sigma3), self.stress_min,
                              self.stress_max),
            "suction": _within("reset option suction", opts.get("suction", self.initial_suction), 0.0,
                               self.suction_max),
            "n": self.disc_bound.check("reset option n", opts.get("n", self.n)),
        }
        ratio = max(state["sigma1"] / state["sigma3"], state["sigma3"] / state["sigma1"])
        if ratio >= self.failure_ratio:
            raise ValueError(f"reset options sigma1 = {state['sigma1']:g}, sigma3 = {state['sigma3']:g} kPa: stress "
                             f"ratio {ratio:.3g} is at or beyond failure_ratio = {self.failure_ratio:g}")
        if "specimen_seed" in opts:
            state["specimen_seed"] = bounds.SEED.check("reset option specimen_seed", opts["specimen_seed"])
        return state
