"""The virtual triaxial (biaxial) cell: set net stress, set suction, wet.

A :class:`TriaxialCell` owns a :class:`~dem_lab.core.Simulation` and runs *stages* on it, as a
technician scripts a suction-controlled triaxial cell (seed section 3.2, 4.1):

* :meth:`set_suction` (kPa -> ``sigma_0(s)`` -> ``P_s``, Eq. 4 inverted) or :meth:`set_adhesion`
  (``P_s`` in N, the paper's mode);
* :meth:`compress` isotropically to a net stress ``p`` (kPa) and hold it to equilibrium;
* :meth:`load` to any net stresses ``sigma1``, ``sigma3`` (kPa);
* :meth:`hold` a principal stress ratio on a ``constant_p`` or ``constant_sigma3`` path;
* :meth:`wet`: release ``P_s`` to zero in increments (or at a rate) at the current stress state;
* :meth:`shear` at a constant axial strain rate on either path.

Net stresses are in kPa at this API, SI inside. Every stage appends records to
:attr:`results` (docs/results.md); a stage that cannot reach its target within
``Fidelity.max_stage_steps`` raises :class:`StageError` naming the stage, the target and how far
it got, after recording the state it reached (and writing ``autosave`` if given).

Stage control (docs/physics.md, "Stage control"): a stress-controlled stage (``compress``,
``load``, ``hold``, each ``wet`` increment) ends at equilibrium by default, or, with
``duration`` (s of physical time, per stage or as the cell's ``stage_duration``), once it has
held its target stresses for that long after first reaching them. Under density scaling the
simulated hold is ``duration * sqrt(mass_scale)``: the rearrangement time ``d sqrt(rho / p)``
grows with the square root of the density. Every record says what ended its stage
(``end_reason``: ``set``, ``equilibrium``, ``duration``, ``strain``, ``step_limit``,
``failed``).

``P_s`` and suction (``suction_P_s_mode`` in attrs): ``P_s`` is computed from the suction and the
current void ratio when the suction is set or changed (each wetting increment) and then stays
fixed while the specimen deforms ("fixed"). With ``track_void_ratio=True`` it is recomputed from
the current ``e`` at every servo update ("tracks_e").
"""

from __future__ import annotations

import functools
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
import xarray as xr
from tqdm.auto import tqdm

from .. import __version__, bounds
from ..bounds import EQUILIBRIUM, check_duration
from ..core import Material, Simulation, SimulationError
from ..core.material import DEFAULT_THICKNESS
from ..core.measure import (
    contact_network,
    fabric_anisotropy,
    mechanical_coordination,
    unbalanced_force_sum,
    wall_overlap_sums,
)
from ..core.state import ContactTable
from ..core.walls import BOTTOM, LEFT, RIGHT, TOP, WALL_AXIS, WALL_SIDE
from ..specimen import Specimen
from . import servo
from .fidelity import Fidelity
from .records import RecordBuffer
from .suction import SuctionModel, bonding_stress

PATHS = ("constant_p", "constant_sigma3")
THICKNESS_CONVENTION = (
    "2D slab of out-of-plane thickness material_thickness (m): contact stiffness and damping = "
    "Table I value (per unit length) x thickness; disc mass = density pi r^2 thickness; P_s in N per "
    "contact; stress = wall force / (wall length x thickness). Default thickness pi R_m makes the 2D "
    "mean-field bonding stress equal seed Eq. 4 at coordination 4."
)


STAGES = ("set_suction", "set_adhesion", "compress", "load", "hold", "wet", "shear")
END_REASONS = ("set", "equilibrium", "duration", "strain", "step_limit", "failed")
#: variables ``save`` writes besides the records, all needed by ``restore``
SAVED_STATE = ("radius", *(f"state_{k}" for k in (
    "pos", "vel", "omega", "pos_ref", "force", "torque", "wall_fs", "wall_fn", "wall_ft", "pair_i", "pair_j",
    "pair_fs", "pair_fn", "pair_ft", "wall_pos", "wall_vel", "wall_load", "wall_shear", "wall_load_mean",
    "wall_contacts")))


class StageError(RuntimeError):
    """A stage could not reach its target (or the DEM failed); the records so far are kept."""


def _stepping(gen_method):
    """Make a generator stage method callable as a plain method that runs to completion.

    ``TriaxialCell.compress(cell, p=98)`` drives the stage on the cell's own simulation;
    ``TriaxialCell.compress.steps(cell, p=98)`` is the generator (see ``stage_steps``).
    """
    @functools.wraps(gen_method)
    def run(self, *args, **kwargs):
        return self._drive(gen_method(self, *args, **kwargs))
    run.steps = gen_method
    return run


def _no_steps(method, cell, kwargs):
    return method(cell, **kwargs)
    yield  # a generator that runs the stage at the first next() and asks for no steps


def network_dt_fraction(local_damping: float) -> float:
    """Largest safe ``dt`` of a dense specimen as a fraction of the single-contact critical step.

    Measured on a jammed 800-disc pack at Table I (docs/benchmarks.md): stable up to 0.36-0.39 at
    coordination 3.3-3.7 without local damping, 0.34 / 0.31 / 0.29 / 0.25 with alpha = 0.1 / 0.2 /
    0.3 / 0.5. This line stays ~10 % below those points: 0.33 at alpha = 0, 0.255 at 0.3.
    """
    return 0.33 - 0.25 * local_damping


def _check_network_dt(sim: Simulation) -> None:
    limit = network_dt_fraction(sim.local_damping) * sim.dt_critical
    if sim.dt > limit:
        raise ValueError(
            f"dt = {sim.dt:.4g} s is unstable for a dense specimen: need dt <= {limit:.4g} s "
            f"({network_dt_fraction(sim.local_damping):.3g} x the single-contact critical step "
            f"{sim.dt_critical:.4g} s at local_damping = {sim.local_damping:g})")


def _check_stress(name: str, value: float) -> float:
    return bounds.STRESS_KPA.check(name, value)


def _refuse_other_path_stress(path, p, sigma3) -> None:
    """``p`` applies on ``constant_p`` only and ``sigma3`` on ``constant_sigma3`` only: refused, not ignored."""
    other = ("sigma3", sigma3) if path == "constant_p" else ("p", p) if path == "constant_sigma3" else (None, None)
    if other[1] is not None:
        raise ValueError(f"{other[0]} = {other[1]!r} kPa: does not apply on path {path!r} "
                         f"(give {'p' if path == 'constant_p' else 'sigma3'} instead)")


class TriaxialCell:
    """A biaxial specimen between four servo-controlled walls (see module docstring).

    Parameters
    ----------
    specimen : the specimen to test (e.g. ``Specimen.paper(n=800, seed=0)``).
    material : contact material, Table I by default (thickness ``pi R_m``).
    fidelity : numerical settings, :meth:`Fidelity.paper` by default.
    suction_model : suction -> suction stress hyperbola (``a``, ``b``).
    track_void_ratio : recompute ``P_s`` from suction at the current ``e`` continuously.
    autosave : path written after every stage and before a stage error is raised.
    progress : show progress bars (default: when stderr is a terminal).
    stage_duration : default control of the stress-controlled stages: ``None`` (to equilibrium)
        or a time in s of physical time held after the target stresses are first reached
        (module docstring); each stage's ``duration`` overrides it.
    threads : Numba threads of the step kernel (``Simulation.threads``); ``None`` (default) steps on
        the calling thread. Results are bit-identical on any count; extra threads pay only on
        free cores (docs/benchmarks.md: 1.5x on 2 cores for the paper specimen).
    """

    def __init__(self, specimen: Specimen, material: Material | None = None, fidelity: Fidelity | None = None,
                 suction_model: SuctionModel | None = None, track_void_ratio: bool = False,
                 autosave=None, progress: bool | None = None, threads: int | None = None,
                 stage_duration: float | None = None, _sim: Simulation | None = None):
        self.specimen = specimen
        self.material = material or Material(thickness=DEFAULT_THICKNESS)
        self.fidelity = fidelity or Fidelity.paper()
        self.suction_model = suction_model or SuctionModel()
        self.track_void_ratio = bool(track_void_ratio)
        self.autosave = Path(autosave) if autosave else None
        self.progress = sys.stderr.isatty() if progress is None else bool(progress)
        if stage_duration == EQUILIBRIUM:
            stage_duration = None
        self.stage_duration = check_duration("stage_duration", stage_duration)
        f = self.fidelity
        if _sim is None:
            _sim = Simulation(specimen.pos, specimen.radius, specimen.wall_pos, self.material, dt=1e-12,
                              local_damping=f.local_damping, mass_scale=f.mass_scale)
            _sim.dt = f.dt if f.dt is not None else f.dt_fraction * _sim.dt_critical
            _check_network_dt(_sim)
        _sim.threads = threads
        self.sim = _sim
        w = np.asarray(specimen.wall_pos, dtype=float)
        self.width0 = float(w[RIGHT] - w[LEFT])
        self.height0 = float(w[TOP] - w[BOTTOM])
        self.solid_area = float(np.sum(np.pi * self.sim.radius**2))
        self.d_mean = float(2.0 * np.mean(self.sim.radius))
        self.r_m = specimen.mean_radius
        self.suction = math.nan
        self.target = {"sigma1": 0.0, "sigma3": 0.0}  # kPa, the stress state the cell holds
        self.stage_index = -1
        self.records = RecordBuffer(f.n_angle_bins)
        self._elastic_now = (-1, 0.0, 0.0)  # (step, sigma1, sigma3 kPa) of the servo loop's last reading

    # ================================================================== user API: stages
    def set_suction(self, suction: float) -> float:
        """Set matric suction ``s`` (kPa); returns the resulting ``P_s`` (N).

        ``P_s = pi^2 R_m^2 (1 + e) sigma_0(s) / 2`` (Eq. 4 inverted) with the hyperbolic
        ``sigma_0(s) = s / (a + b s)`` at the specimen's current void ratio.
        """
        self._apply_suction(bounds.SUCTION_KPA.check("suction", suction))
        self._begin("set_suction")
        self._record(end=True, reason="set")
        self._autosave()
        return self.sim.p_s

    def set_adhesion(self, p_s: float) -> None:
        """Set the adhesive force ``P_s`` (N) directly (the paper's mode; suction becomes NaN)."""
        self.sim.p_s = bounds.P_S_N.check("P_s", p_s)
        self.suction = math.nan
        self._begin("set_adhesion")
        self._record(end=True, reason="set")
        self._autosave()

    @_stepping
    def compress(self, p: float, duration: float | str | None = None) -> None:
        """Isotropic compression (or unloading) to net stress ``p`` (kPa), held to equilibrium or
        for ``duration`` s (default the cell's ``stage_duration``)."""
        p = _check_stress("p", p)
        hold = self._hold_time(duration)
        self.target = {"sigma1": p, "sigma3": p}
        self._begin("compress")
        reason = yield from self._servo_to_target(f"compress to p = {p:g} kPa", hold)
        self._end(reason)

    @_stepping
    def load(self, sigma1: float, sigma3: float, duration: float | str | None = None) -> None:
        """Servo to the net stresses ``sigma1`` (axial) and ``sigma3`` (lateral), in kPa, and hold
        (to equilibrium or for ``duration`` s, as :meth:`compress`).

        The general stress-controlled stage (``compress`` and ``hold`` are special cases); the
        Gymnasium env applies its stress increments through it.
        """
        s1, s3 = _check_stress("sigma1", sigma1), _check_stress("sigma3", sigma3)
        hold = self._hold_time(duration)
        self.target = {"sigma1": s1, "sigma3": s3}
        self._begin("load")
        reason = yield from self._servo_to_target(f"load to sigma1 = {s1:.4g} kPa, sigma3 = {s3:.4g} kPa", hold)
        self._end(reason)

    @_stepping
    def hold(self, stress_ratio: float, path: str = "constant_p", p: float | None = None,
             sigma3: float | None = None, duration: float | str | None = None) -> None:
        """Load along ``path`` to ``sigma1 / sigma3 = stress_ratio`` and hold that stress state
        (to equilibrium or for ``duration`` s, as :meth:`compress`).

        ``constant_p`` keeps ``p`` (default the current target ``p``): ``sigma1 = 2pR/(1+R)``,
        ``sigma3 = 2p/(1+R)``; ``constant_sigma3`` keeps ``sigma3`` (default the current target)
        with ``sigma1 = R sigma3``.
        """
        stress_ratio = bounds.STRESS_RATIO.check("stress_ratio", stress_ratio)
        _refuse_other_path_stress(path, p, sigma3)
        self._need_stress_state("hold")
        s1, s3 = self._path_targets(path, stress_ratio, p, sigma3)
        hold = self._hold_time(duration)
        self.target = {"sigma1": s1, "sigma3": s3}
        self._begin("hold")
        reason = yield from self._servo_to_target(f"hold stress ratio {stress_ratio:g} on {path} "
                                                  f"(sigma1 = {s1:.4g} kPa, sigma3 = {s3:.4g} kPa)", hold)
        self._end(reason)

    @_stepping
    def wet(self, increments: int | None = None, rate: float | None = None,
            duration: float | str | None = None) -> None:
        """Release ``P_s`` (or suction) to zero at the current stress state (seed section 3.2).

        ``increments`` equal decrements (default ``Fidelity.wet_increments``), each held to
        equilibrium or for ``duration`` s; or, with ``rate`` (N/s of ``P_s``, or kPa/s of suction
        in suction mode), a continuous release while the servo holds the stresses, then a hold to
        equilibrium or for ``duration`` s once the bond is zero (the whole release is one increment).
        """
        if self.sim.p_s <= 0.0 and not (self.suction > 0.0):
            raise ValueError(f"wet: nothing to release (P_s = {self.sim.p_s!r} N, suction = {self.suction!r} kPa); "
                             "call set_suction() or set_adhesion() first")
        suction_mode = math.isfinite(self.suction)
        if increments is not None:
            increments = bounds.WET_INCREMENTS.check("increments", increments)
        if rate is not None:
            rate = (bounds.RELEASE_RATE_KPA_PER_S if suction_mode else bounds.RELEASE_RATE_N_PER_S).check("rate", rate)
        self._need_stress_state("wet")
        hold = self._hold_time(duration)
        start = self.suction if suction_mode else self.sim.p_s
        self._begin("wet")
        self._snapshot("start:wet")
        if rate is not None:
            t0 = self.sim.time

            def release():
                self._set_release_level(suction_mode, max(start - rate * (self.sim.time - t0), 0.0))
                return self.sim.p_s == 0.0
            reason = yield from self._servo_to_target("wet at a rate", hold, until=release)
        else:
            n = int(increments or self.fidelity.wet_increments)
            for k in range(1, n + 1):
                self._set_release_level(suction_mode, start * (1.0 - k / n))
                reason = yield from self._servo_to_target(f"wet increment {k}/{n}", hold)
                if k < n:
                    self._record()
        self._end(reason, snapshot_label="end:wet")

    @_stepping
    def shear(self, path: str = "constant_p", axial_strain: float = 0.10, p: float | None = None,
              sigma3: float | None = None, strain_rate: float | None = None) -> None:
        """Strain-controlled shear: the axial walls compress by ``axial_strain`` (this stage).

        ``constant_p`` holds ``p`` (default the current target, e.g. 196 kPa) by servoing
        ``sigma3 = 2p - sigma1``; ``constant_sigma3`` holds ``sigma3`` (default the current
        target, e.g. 98 kPa). ``strain_rate`` (1/s) defaults to the inertial-number cap.
        """
        axial_strain = bounds.AXIAL_STRAIN.check("axial_strain", axial_strain)
        if strain_rate is not None:
            strain_rate = bounds.STRAIN_RATE_PER_S.check("strain_rate", strain_rate)
        self._need_stress_state("shear")
        if path not in PATHS:
            raise ValueError(f"path = {path!r}: must be one of {PATHS}")
        _refuse_other_path_stress(path, p, sigma3)
        p_hold = _check_stress("p", p) if p is not None else 0.5 * (self.target["sigma1"] + self.target["sigma3"])
        s3_hold = _check_stress("sigma3", sigma3) if sigma3 is not None else self.target["sigma3"]
        rate = strain_rate or servo.max_strain_rate(self.fidelity.inertial_number, p_hold * 1e3,
                                                    self.sim.mass_scale * self.material.density, self.d_mean)
        self._begin("shear")
        eps_end = self._strains()[0] + axial_strain
        lateral = ("p", p_hold) if path == "constant_p" else ("sigma3", s3_hold)
        yield from self._run(f"shear on {path} to axial strain +{axial_strain:g}", axial_rate=rate,
                             lateral=lateral, stop=lambda: "strain" if self._strains()[0] >= eps_end else None,
                             progress_total=axial_strain,
                             progress_value=lambda: axial_strain - (eps_end - self._strains()[0]))
        s1, s3 = self._wall_stresses_kpa()
        self.target = {"sigma1": s1, "sigma3": s3}
        self._end("strain")

    def stage_steps(self, name: str, **kwargs):
        """The stage ``name`` (e.g. ``"compress"``) as a generator of step requests.

        Each ``next()``/``send(None)`` returns the number of DEM steps to run on ``self.sim``
        before resuming; a driver that runs many cells' steps in one batched call uses this.
        A :class:`~dem_lab.core.SimulationError` from those steps goes back in with ``throw``.
        """
        method = getattr(type(self), name, None)
        if name not in STAGES or method is None:
            raise ValueError(f"stage = {name!r}: must be one of {STAGES}")
        if hasattr(method, "steps"):
            return method.steps(self, **kwargs)
        return _no_steps(method, self, kwargs)

    def _drive(self, steps):
        """Run a stage generator on this cell's own simulation; return the stage's value."""
        try:
            n = next(steps)
            while True:
                try:
                    self.sim.run(n)
                except SimulationError as exc:
                    n = steps.throw(exc)
                    continue
                n = steps.send(None)
        except StopIteration as stop:
            return stop.value

    # ================================================================== results and files
    @property
    def results(self) -> xr.Dataset:
        """Every record so far as an ``xarray.Dataset`` (docs/results.md)."""
        return self.records.dataset(self.sim.radius, self._attrs())

    def save(self, path) -> None:
        """Write results plus the full state (atomic); :meth:`restore` continues bit-identically."""
        ds = self.results
        sim, c = self.sim, self.sim.contacts
        state = c.arrays()
        ds["state_pos"] = (("particle", "xy"), sim.pos.copy())
        ds["state_vel"] = (("particle", "xy"), sim.vel.copy())
        ds["state_omega"] = ("particle", sim.omega.copy())
        ds["state_pos_ref"] = (("particle", "xy"), sim.pos_ref.copy())
        ds["state_force"] = (("particle", "xy"), sim.force.copy())
        ds["state_torque"] = ("particle", sim.torque.copy())
        for name in ("wall_fs", "wall_fn", "wall_ft"):
            ds["state_" + name] = (("particle", "wall"), state[name])
        for name in ("pair_i", "pair_j", "pair_fs", "pair_fn", "pair_ft"):
            ds["state_" + name] = ("pair", state[name])
        for name in ("wall_pos", "wall_vel", "wall_load", "wall_shear", "wall_load_mean"):
            ds["state_" + name] = ("wall", getattr(sim, name).copy())
        ds["state_wall_contacts"] = ("wall", sim.wall_contacts.copy())
        for v in ds.data_vars:
            if v.startswith("state_"):
                ds[v].attrs = {"long_name": "saved simulation state (restart)", "units": "SI"}
        ds.attrs["state_json"] = json.dumps({
            "step_count": sim.step_count, "time": sim.time, "rebuilds": sim.rebuilds, "dt": sim.dt,
            "p_s": sim.p_s, "suction": self.suction, "target": self.target, "stage_index": self.stage_index,
            "needs_build": bool(sim._needs_build), "skin": sim.skin,
        })
        _write_atomic(ds, Path(path))

    @classmethod
    def restore(cls, path, autosave=None, progress: bool | None = None, threads: int | None = None) -> TriaxialCell:
        """Rebuild a cell saved by :meth:`save`; it continues exactly as the original would (on any
        ``threads``: a performance setting, not saved)."""
        try:
            with xr.open_dataset(path, engine="netcdf4") as ds:
                ds = ds.load()
        except (OSError, ValueError) as exc:   # missing, truncated or not netCDF
            raise ValueError(f"{path}: cannot read a saved cell: {type(exc).__name__}: {exc}") from exc
        if "state_json" not in ds.attrs:
            raise ValueError(f"{path}: not a saved cell (no state_json attribute); "
                             "results-only files cannot be restored")
        missing = [v for v in SAVED_STATE if v not in ds.variables]
        if missing:
            raise ValueError(f"{path}: not a complete saved cell: no variable {', '.join(missing)}")
        st = json.loads(ds.attrs["state_json"])
        attrs = ds.attrs
        material = Material.from_attrs(attrs)
        fidelity = Fidelity.from_attrs(attrs)
        spec = Specimen(ds["state_pos"].values, ds["radius"].values,
                        np.array(json.loads(attrs["cell_initial_wall_pos"])),
                        json.loads(attrs["specimen_json"]))
        n = spec.n
        table = ContactTable.from_arrays(n, {k: ds["state_" + k].values for k in
                                            ("pair_i", "pair_j", "pair_fs", "pair_fn", "pair_ft",
                                             "wall_fs", "wall_fn", "wall_ft")})
        sim = Simulation(ds["state_pos"].values, ds["radius"].values, ds["state_wall_pos"].values, material,
                         dt=st["dt"], p_s=st["p_s"], local_damping=fidelity.local_damping,
                         mass_scale=fidelity.mass_scale, skin=st["skin"], vel=ds["state_vel"].values,
                         omega=ds["state_omega"].values, contacts=table)
        sim.pos_ref[:] = ds["state_pos_ref"].values
        sim.force[:] = ds["state_force"].values
        sim.torque[:] = ds["state_torque"].values
        for name in ("wall_vel", "wall_load", "wall_shear", "wall_load_mean"):
            getattr(sim, name)[:] = ds["state_" + name].values
        sim.wall_contacts[:] = ds["state_wall_contacts"].values
        sim._needs_build = st["needs_build"]
        sim.step_count, sim.time, sim.rebuilds = st["step_count"], st["time"], st["rebuilds"]
        model = SuctionModel(float(attrs["suction_a"]), float(attrs["suction_b"]))
        duration = float(attrs.get("stage_duration", math.nan))
        cell = cls(spec, material, fidelity, model, bool(attrs["suction_track_void_ratio"]),
                   autosave=autosave, progress=progress, threads=threads,
                   stage_duration=None if math.isnan(duration) else duration, _sim=sim)
        cell.suction = st["suction"]
        cell.target = st["target"]
        cell.stage_index = st["stage_index"]
        cell.records = RecordBuffer.from_dataset(ds)
        return cell

    # ================================================================== internals
    def _attrs(self) -> dict:
        attrs = {
            "title": "dem-lab virtual triaxial cell results", "dem_lab_version": __version__,
            "seed": int(self.specimen.info.get("seed", -1)), "thickness_convention": THICKNESS_CONVENTION,
            "R_m": self.r_m, "R_m_units": "m", "dt": self.sim.dt, "dt_critical": self.sim.dt_critical,
            "suction_a": self.suction_model.a, "suction_b": self.suction_model.b, "suction_b_units": "1/kPa",
            "suction_model": "sigma_0(s) = s / (a + b s) (kPa); P_s = pi^2 R_m^2 (1 + e) sigma_0 / 2 (seed Eq. 4)",
            "suction_P_s_mode": "tracks_e" if self.track_void_ratio else "fixed",
            "suction_track_void_ratio": int(self.track_void_ratio),
            "stage_duration": math.nan if self.stage_duration is None else self.stage_duration,
            "stage_duration_units": "s of physical time (NaN: stages end at equilibrium)",
            "cell_initial_wall_pos": json.dumps([float(v) for v in self.specimen.wall_pos]),
            "specimen_json": json.dumps(self.specimen.info),
            "axes": "axial = vertical y (sigma1, eps1); lateral = horizontal x (sigma3, eps3); compression positive",
        }
        attrs.update(self.material.to_attrs())
        attrs.update(self.fidelity.to_attrs())
        attrs.update({f"specimen_{k}": v for k, v in self.specimen.info.items()})
        return attrs

    def _need_stress_state(self, stage: str) -> None:
        if self.target["sigma1"] <= 0.0 or self.target["sigma3"] <= 0.0:
            raise ValueError(f"{stage}: no stress state to hold yet (target sigma1 = {self.target['sigma1']} kPa, "
                             f"sigma3 = {self.target['sigma3']} kPa); call compress(p) first")

    def _path_targets(self, path, ratio, p, sigma3):
        if path == "constant_p":
            p = _check_stress("p", p) if p is not None else 0.5 * (self.target["sigma1"] + self.target["sigma3"])
            return 2.0 * p * ratio / (1.0 + ratio), 2.0 * p / (1.0 + ratio)
        if path == "constant_sigma3":
            s3 = _check_stress("sigma3", sigma3) if sigma3 is not None else self.target["sigma3"]
            return ratio * s3, s3
        raise ValueError(f"path = {path!r}: must be one of {PATHS}")

    def _apply_suction(self, s: float) -> None:
        self.suction = s
        self.sim.p_s = self.suction_model.adhesive_force(s, self.r_m, self._void_ratio())

    def _set_release_level(self, suction_mode: bool, level: float) -> None:
        if suction_mode:
            self._apply_suction(level)
        else:
            self.sim.p_s = level

    def _begin(self, kind: str) -> None:
        self.stage_index += 1
        self._stage = kind
        self._v_int = [0.0, 0.0]  # servo integral terms (lateral, axial), m/s

    def _end(self, reason: str, snapshot_label: str | None = None) -> None:
        self._record(end=True, reason=reason)
        self._snapshot(snapshot_label or f"end:{self._stage}")
        self._autosave()

    def _hold_time(self, duration) -> float | None:
        """Simulated seconds a stage holds its target (``None``: to equilibrium).

        ``duration`` is physical time (default the cell's ``stage_duration``); under density
        scaling the simulated time is ``duration * sqrt(mass_scale)`` (module docstring).
        """
        d = self.stage_duration if duration is None else check_duration("duration", duration)
        if d is None or d == EQUILIBRIUM:
            return None
        hold = d * math.sqrt(self.sim.mass_scale)
        if hold / self.sim.dt > self.fidelity.max_stage_steps:
            raise ValueError(f"duration = {d:g} s needs {hold / self.sim.dt:.4g} steps of dt = {self.sim.dt:.4g} s "
                             f"(mass_scale {self.sim.mass_scale:g}), more than Fidelity.max_stage_steps = "
                             f"{self.fidelity.max_stage_steps}")
        return hold

    def _autosave(self) -> None:
        if self.autosave:
            self.save(self.autosave)

    # -- the servo loop -------------------------------------------------------------------
    def _servo_to_target(self, what: str, hold: float | None, until=None):
        """Stress control of both axes at ``self.target`` (and ``until()`` first) until equilibrium
        (``hold`` None) or for ``hold`` simulated seconds after the wall stresses first reach the
        target within ``Fidelity.stress_tol``; returns the end reason."""
        if hold is None:
            def done():
                return "equilibrium" if (until is None or until()) and self._at_equilibrium() else None
        else:
            reached = []

            def done():
                if not reached:
                    if (until is not None and not until()) or not self._stresses_at_target():
                        return None
                    reached.append(self.sim.time)
                # half a step of slack: the time is a sum of dt
                return "duration" if self.sim.time - reached[0] >= hold - 0.5 * self.sim.dt else None
        return (yield from self._run(what, axial_rate=None, lateral=("sigma3", self.target["sigma3"]), stop=done))

    def _run(self, what, axial_rate, lateral, stop, progress_total=None, progress_value=None):
        """The servo loop of every stage, as a generator: it yields the number of DEM steps to run
        next and the driver (:meth:`_drive`, or a batched driver) runs them on ``self.sim``.
        ``stop()`` returns the end reason (or None to go on); the loop returns it."""
        f, sim = self.fidelity, self.sim
        interval_time = f.servo_interval * sim.dt
        rho = sim.mass_scale * self.material.density
        steps0 = sim.step_count
        reason = None
        next_record = steps0 + f.record_interval
        bar = tqdm(total=progress_total, desc=what, disable=not self.progress, leave=False,
                   unit="strain" if progress_total else "step")
        try:
            while True:
                s1, s3 = self._elastic_wall_stresses_kpa()
                self._elastic_now = (sim.step_count, s1, s3)  # for stop() at this same step
                if sim.step_count > steps0:
                    reason = stop()
                    if reason:
                        break
                if sim.step_count - steps0 >= f.max_stage_steps:
                    self._record()
                    self.records.close_stage(self.stage_index, "step_limit")
                    if self.autosave:
                        self.save(self.autosave)
                    raise StageError(
                        f"stage {self.stage_index} ({self._stage}: {what}) did not reach its target within "
                        f"{f.max_stage_steps} steps: target sigma1 = {self.target['sigma1']:.4g} kPa, "
                        f"sigma3 = {self.target['sigma3']:.4g} kPa; reached sigma1 = {s1:.4g} kPa, "
                        f"sigma3 = {s3:.4g} kPa, unbalanced force = {self._unbalanced():.3g} "
                        f"(tolerances: stress {f.stress_tol:g}, unbalanced {f.unbalanced_tol:g})")
                if self.track_void_ratio and math.isfinite(self.suction):
                    self._apply_suction(self.suction)
                self._set_wall_speeds(s1, s3, axial_rate, lateral, interval_time, rho)
                try:
                    yield f.servo_interval
                except SimulationError as exc:
                    self.records.close_stage(self.stage_index, "failed")
                    if self.autosave:
                        self.save(self.autosave)
                    raise StageError(f"stage {self.stage_index} ({self._stage}: {what}) failed at step "
                                     f"{exc.step}, disc {exc.particle}: {exc}") from exc
                if sim.step_count >= next_record:
                    self._record()
                    next_record += f.record_interval
                if progress_value is not None:
                    bar.n = min(progress_value(), progress_total)
                    bar.refresh()
                else:
                    bar.update(f.servo_interval)
        finally:
            bar.close()
        sim.wall_vel[:] = 0.0
        return reason

    def _set_wall_speeds(self, s1, s3, axial_rate, lateral, interval_time, rho) -> None:
        sim, f = self.sim, self.fidelity
        w = sim.wall_pos
        width, height = w[RIGHT] - w[LEFT], w[TOP] - w[BOTTOM]
        kind, value = lateral
        s3_target = max(2.0 * value - s1, 1e-3) if kind == "p" else value
        s1_target = self.target["sigma1"]
        p_ref = 1e3 * min(0.5 * (s1 + s3), 0.5 * (s1_target + s3_target))
        rate_cap = servo.max_strain_rate(f.inertial_number, p_ref, rho, self.d_mean)
        t = self.material.thickness
        modulus = self.material.kn_pp
        c_w = self.material.etan_pw * t
        nc = sim.wall_contacts
        # laterally the walls must be free to follow dilation faster than the axial rate
        lateral_cap = rate_cap if axial_rate is None else max(rate_cap, 4.0 * axial_rate)
        v3, self._v_int[0] = servo.servo_speed(
            s3_target * 1e3, s3 * 1e3, height, width, t, modulus, c_w * max(1, min(nc[LEFT], nc[RIGHT])),
            f.servo_gain, interval_time, lateral_cap * width / 2, self._v_int[0], f.servo_integral_gain)
        # smoothing (Yade's stressDamping): half the new command, half the old speed; it removes the
        # alternating mode that the wall dashpots feed back into the force
        if axial_rate is not None:
            # feed-forward: an isochoric specimen would extend laterally at the axial rate; the
            # servo then corrects only for dilatancy and the path
            v3 -= axial_rate * width / 2
        v3 = servo.SMOOTHING * v3 + (1.0 - servo.SMOOTHING) * sim.wall_vel[LEFT]
        servo.set_axis_speed(sim.wall_vel, 0, v3)
        if axial_rate is None:
            v1, self._v_int[1] = servo.servo_speed(
                s1_target * 1e3, s1 * 1e3, width, height, t, modulus, c_w * max(1, min(nc[BOTTOM], nc[TOP])),
                f.servo_gain, interval_time, rate_cap * height / 2, self._v_int[1], f.servo_integral_gain)
            v1 = servo.SMOOTHING * v1 + (1.0 - servo.SMOOTHING) * sim.wall_vel[BOTTOM]
        else:
            v1 = axial_rate * height / 2
        servo.set_axis_speed(sim.wall_vel, 1, v1)

    def _stresses_at_target(self) -> bool:
        """The elastic wall stresses (the servo's reading) within ``stress_tol`` of the target."""
        step, s1, s3 = self._elastic_now
        if step != self.sim.step_count:
            s1, s3 = self._elastic_wall_stresses_kpa()
        tol = self.fidelity.stress_tol
        return (abs(s1 - self.target["sigma1"]) <= tol * self.target["sigma1"]
                and abs(s3 - self.target["sigma3"]) <= tol * self.target["sigma3"])

    def _at_equilibrium(self) -> bool:
        if not self._stresses_at_target():
            return False
        tol = self.fidelity.stress_tol
        if self._unbalanced() > self.fidelity.unbalanced_tol:
            return False
        # quasi-static: the axial contact (Love-Weber) stress must agree with the axial walls, i.e.
        # no inertial stress is left. Only the axial component: with frictionless lateral walls it
        # equals the wall stress exactly at rest, while platen friction (end restraint) makes the
        # mean lateral stress differ from the lateral walls' even at rest.
        c1, _ = self._contact_stresses_kpa()
        return abs(c1 - self._wall_stresses_kpa(instantaneous=True)[0]) <= tol * self.target["sigma1"]

    # -- measurements ---------------------------------------------------------------------
    def _elastic_wall_stresses_kpa(self):
        """``(sigma1, sigma3)`` (kPa) from the wall contact springs alone, ``sum k'_N delta``.

        The servo reads this: a disc hitting a wall gives a dashpot force spike (``eta' v`` is
        ~100x the force a kPa-level stress puts on a disc) that would make the wall retreat;
        at rest the dashpot forces vanish and this equals the wall stress.
        """
        sim = self.sim
        overlaps = wall_overlap_sums(sim.pos, sim.radius, sim.wall_pos, WALL_AXIS, WALL_SIDE)
        load = self.material.kn_pw * self.material.thickness * overlaps
        s1, s3 = servo.wall_stresses(load, sim.wall_pos, self.material.thickness)
        return s1 / 1e3, s3 / 1e3

    def _wall_stresses_kpa(self, instantaneous: bool = False):
        """``(sigma1, sigma3)`` (kPa) from the wall loads averaged over the last servo interval
        (or of the last step, to compare with the contact stress of that step)."""
        load = self.sim.wall_load if instantaneous else self.sim.wall_load_mean
        s1, s3 = servo.wall_stresses(load, self.sim.wall_pos, self.material.thickness)
        return s1 / 1e3, s3 / 1e3

    def _network(self):
        sim, c = self.sim, self.sim.contacts
        return contact_network(sim.pos, sim.radius, c.pair_i, c.pair_j, c.pair_fn, c.pair_ft, int(c.n_pairs[0]),
                               c.wall_fn, c.wall_ft, WALL_AXIS, WALL_SIDE, sim.wall_pos, sim.p_s,
                               self.material.mu_pp, self.fidelity.n_angle_bins)

    def _contact_stresses_kpa(self, lw=None):
        """``(sigma1, sigma3)`` in kPa from the Love-Weber average (``core.measure``)."""
        if lw is None:
            lw = self._network()[5]
        w = self.sim.wall_pos
        area_t = (w[RIGHT] - w[LEFT]) * (w[TOP] - w[BOTTOM]) * self.material.thickness
        return -lw[3] / area_t / 1e3, -lw[0] / area_t / 1e3

    def _strains(self):
        w = self.sim.wall_pos
        eps1 = (self.height0 - (w[TOP] - w[BOTTOM])) / self.height0
        eps3 = (self.width0 - (w[RIGHT] - w[LEFT])) / self.width0
        return eps1, eps3

    def _void_ratio(self) -> float:
        w = self.sim.wall_pos
        return (w[RIGHT] - w[LEFT]) * (w[TOP] - w[BOTTOM]) / self.solid_area - 1.0

    def _unbalanced(self) -> float:
        c = self.sim.contacts
        k = int(c.n_pairs[0])
        fn = c.pair_fn[:k]
        n_touching = int(np.count_nonzero(fn))  # N >= 0: non-zero means touching
        if n_touching == 0:
            return math.inf
        return unbalanced_force_sum(self.sim.force) / self.sim.n / (float(fn.sum()) / n_touching)

    def _record(self, end: bool = False, reason: str = "") -> None:
        """Append a record; ``end`` closes the stage and gives every record of it ``reason``."""
        sim = self.sim
        hist, rho_sum, rho_cnt, per_disc, fabric, lw, n_pp, _, rho_total, rho_n = self._network()
        w = sim.wall_pos
        width, height = w[RIGHT] - w[LEFT], w[TOP] - w[BOTTOM]
        c1, c3 = self._contact_stresses_kpa(lw)
        s1, s3 = self._wall_stresses_kpa()
        eps1, eps3 = self._strains()
        p = 0.5 * (s1 + s3)
        v = sim.wall_vel
        rate = max(abs(v[BOTTOM] - v[TOP]) / height, abs(v[LEFT] - v[RIGHT]) / width)
        rho = sim.mass_scale * self.material.density
        inertial = rate * self.d_mean * math.sqrt(rho / (p * 1e3)) if p > 0 else math.nan
        with np.errstate(invalid="ignore", divide="ignore"):
            rho_by_angle = np.where(rho_cnt > 0, rho_sum / np.maximum(rho_cnt, 1), np.nan)
        self.records.append({
            "time": sim.time, "step": sim.step_count, "stage": self._stage, "stage_index": self.stage_index,
            "end_of_stage": int(end), "sigma1": s1, "sigma3": s3,
            "sigma1_contact": c1, "sigma3_contact": c3,
            "p": p, "q": s1 - s3, "stress_ratio": s1 / s3 if s3 > 0 else math.nan,
            "eps1": eps1, "eps3": eps3, "epsv": eps1 + eps3, "e": self._void_ratio(), "P_s": sim.p_s,
            "suction": self.suction, "coordination": 2.0 * n_pp / sim.n,
            "coordination_mech": mechanical_coordination(per_disc),
            "fabric_anisotropy": fabric_anisotropy(fabric), "unbalanced_force": self._unbalanced(),
            "inertial_number": inertial, "kinetic_energy": sim.kinetic_energy(),
            "rho_mean": rho_total / rho_n if rho_n else math.nan, "max_overlap": self._max_overlap(),
            "contact_normals": hist, "rho_by_angle": rho_by_angle, "end_reason": "",
        })
        if end:
            self.records.close_stage(self.stage_index, reason)

    def _max_overlap(self) -> float:
        sim, c = self.sim, self.sim.contacts
        act = sim.active_pairs()
        if act.size == 0:
            return 0.0
        i, j = c.pair_i[act], c.pair_j[act]
        dist = np.linalg.norm(sim.pos[j] - sim.pos[i], axis=1)
        return float(np.max((sim.radius[i] + sim.radius[j] - dist) / np.minimum(sim.radius[i], sim.radius[j])))

    def _snapshot(self, label: str) -> None:
        sim, c = self.sim, self.sim.contacts
        act = sim.active_pairs()
        self.records.snapshot(label, sim.pos, sim.wall_pos, c.pair_i[act].copy(), c.pair_j[act].copy(),
                              c.pair_fn[act] + sim.p_s)

    def bonding_stress(self) -> float:
        """Seed Eq. 4 bonding stress (kPa) of the current ``P_s`` at the current void ratio."""
        return bonding_stress(self.sim.p_s, self.r_m, self._void_ratio())


def _write_atomic(ds: xr.Dataset, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    try:
        ds.to_netcdf(tmp, engine="netcdf4")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
