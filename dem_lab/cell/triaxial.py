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
grows with the square root of the density. ``compress(p, inertial_number=I)`` loads at a constant
strain rate instead and ends when it reaches ``p``. Every record says what ended its stage
(``end_reason``: ``set``, ``equilibrium``, ``duration``, ``duration_off_target`` (held for
the duration, but the stresses at its end are not within ``Fidelity.stress_tol`` of the target),
``strain``, ``stress``, ``step_limit``, ``failed``, ``hook_error``).

Hooks (``hooks``; docs/results.md, "Hooks"): ``on_record(view)`` runs after each record is
appended and ``every_n_steps=(n, fn)`` runs ``fn(view)`` at the first servo update at or after
each multiple of ``n`` DEM steps, with a read-only :class:`~dem_lab.cell.hooks.CellView` of the
state. They run between the servo loop's chunks of steps, so results are bit-identical with and
without them. An exception in a hook stops the stage: the records so far are kept, the stage's
records end with ``hook_error`` and the cell raises :class:`HookError` (a :class:`StageError`).

Boundary: the specimen's (``Specimen.bounded_by``, ``dem_lab.boundary``): four servo-controlled walls,
or a doubly periodic cell (``core.PeriodicSimulation``) whose strain rates the servo sets (``periodic_servo``), stresses
from the Love-Weber average over the cell (``measurements.PeriodicMeasurements``; docs/physics.md,
"Periodic cell"). The stages, records and files are the same.

The cell's other jobs each have their room: the stage kinds (``stages``: arguments, bounds,
programme keys, end reasons), the stage machinery and servo loop (``stage_loop.StageLoop``, which
this class inherits; the one stage driver is ``batch.drive``), the wall servo (``servo.WallServo``),
the equilibrium test (``equilibrium``), the measurements (``measurements.CellMeasurements``), the
records (``recording.Recorder``, into ``records.RecordBuffer``) and save/restore
(``persistence``, on ``Simulation.state_dict`` / ``Simulation.from_state``).

``P_s`` and suction (``suction_P_s_mode`` in attrs): ``P_s`` is computed from the suction and the
current void ratio when the suction is set or changed (each wetting increment) and then stays
fixed while the specimen deforms ("fixed"). With ``track_void_ratio=True`` it is recomputed from
the current ``e`` at every servo update ("tracks_e").
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import xarray as xr

from .. import bounds, stages
from ..bounds import EQUILIBRIUM, check_duration
from ..core import Material, Simulation
from ..core.material import DEFAULT_THICKNESS
from ..specimen import Specimen, check_boundary
from . import batch, persistence, servo
from .fidelity import Fidelity
from .hooks import Hooks
from .recording import THICKNESS_CONVENTION, Recorder, result_attrs
from .records import RecordBuffer
from .stage_loop import HookError, StageError, StageLoop, _no_steps, _stepping
from .suction import SuctionModel, bonding_stress

PATHS = stages.HOLD_PATHS
__all__ = ["EQUILIBRIUM", "PATHS", "STAGES", "THICKNESS_CONVENTION", "HookError", "StageError", "TriaxialCell"]


RATE_WINDOW_STEPS = 100  # steps over which a constant-rate compress averages its stress reading
STAGES = tuple(stages.STAGES)   # the stage kinds (dem_lab/stages.py)
END_REASONS = tuple(stages.END_REASONS)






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


def _refuse_other_path_stress(path, p, sigma3) -> None:
    """``p`` applies on ``constant_p`` only and ``sigma3`` on ``constant_sigma3`` only (neither on
    ``constant_volume``, which holds no stress): refused, not ignored."""
    if path not in stages.PATH_STRESS:   # an unknown path is refused by the stage itself
        return
    held = stages.PATH_STRESS[path]
    for name, value in (("sigma3", sigma3), ("p", p)):
        if value is not None and held != name:
            raise ValueError(f"{name} = {value!r} kPa: does not apply on path {path!r} "
                             + (f"(give {held} instead)" if held else "(it holds no stress)"))


class TriaxialCell(StageLoop):
    """A biaxial specimen between four servo-controlled walls or in a periodic cell (see module docstring).

    Parameters
    ----------
    specimen : the specimen to test (e.g. ``Specimen.paper(n=800, seed=0)``, or
        ``Specimen.paper(n=800, seed=0, boundary="periodic")`` for a periodic cell).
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
        free cores and with OpenMP as Numba's threading layer (docs/benchmarks.md).
    sim : a simulation of this specimen to continue (:meth:`restore` passes the saved one);
        default a new one at the fidelity's time step.
    on_record : ``on_record(view)`` is called after each record is appended (module docstring).
    every_n_steps : ``(n, fn)``: ``fn(view)`` is called at the first servo update at or after each
        multiple of ``n`` DEM steps (at most once per ``Fidelity.servo_interval`` steps).
    boundary : ``"walls"`` or ``"periodic"``; default the specimen's (``Specimen.boundary``), and a value
        that disagrees with it is refused.
    """

    def __init__(self, specimen: Specimen, material: Material | None = None, fidelity: Fidelity | None = None,
                 suction_model: SuctionModel | None = None, track_void_ratio: bool = False,
                 autosave=None, progress: bool | None = None, threads: int | None = None,
                 stage_duration: float | None = None, sim: Simulation | None = None,
                 on_record=None, every_n_steps=None, boundary: str | None = None):
        if boundary is not None and check_boundary("boundary", boundary) != specimen.boundary:
            raise ValueError(f"boundary = {boundary!r} disagrees with the specimen's boundary "
                             f"{specimen.boundary!r}: generate the specimen with boundary={boundary!r} "
                             "(Specimen.paper / Specimen.generate) or leave boundary out")
        self.boundary = specimen.boundary
        kind = self.bounded_by = specimen.bounded_by
        if sim is not None and sim.boundary != self.boundary:
            raise ValueError(f"sim has boundary {sim.boundary!r}, the specimen {self.boundary!r}")
        self.specimen = specimen
        self.material = material or Material(thickness=DEFAULT_THICKNESS)
        f = self._fidelity = fidelity or Fidelity.paper()
        self.suction_model = suction_model or SuctionModel()
        self.track_void_ratio = bool(track_void_ratio)
        self.autosave = Path(autosave) if autosave else None
        self.progress = sys.stderr.isatty() if progress is None else bool(progress)
        if stage_duration == EQUILIBRIUM:
            stage_duration = None
        self.stage_duration = check_duration("stage_duration", stage_duration)
        if sim is None:
            sim = kind.simulation_class()(specimen.pos, specimen.radius, specimen.shape, self.material, dt=1e-12,
                            local_damping=f.local_damping, mass_scale=f.mass_scale)
            sim.dt = f.dt if f.dt is not None else f.dt_fraction * sim.dt_critical
            _check_network_dt(sim)
        sim.threads = threads
        self.sim = sim
        self.geometry = kind.geometry(specimen.shape, sim.radius)
        self.measure = kind.measurements(sim, self.material, self.geometry, f.n_angle_bins)
        self.servo = kind.servo(f, self.material, self.geometry.d_mean, self.measure)
        self.r_m = specimen.mean_radius
        self.suction = math.nan
        self.target = {"sigma1": 0.0, "sigma3": 0.0}  # kPa, the stress state the cell holds
        self.stage_index = -1
        self.records = RecordBuffer(f.n_angle_bins)
        self._reading = (-1, 0.0, 0.0)  # (step, sigma1, sigma3 kPa) of the servo loop's last reading
        self.hooks = Hooks(on_record, every_n_steps, sim.step_count)

    @property
    def fidelity(self) -> Fidelity:
        """The numerical settings; a new value reaches the servo and the measurements."""
        return self._fidelity

    @fidelity.setter
    def fidelity(self, value: Fidelity) -> None:
        self._fidelity = value
        self.servo.fidelity = value
        self.measure.n_angle_bins = value.n_angle_bins

    @property
    def records(self) -> RecordBuffer:
        """The records and snapshots so far (``records.RecordBuffer``)."""
        return self.recorder.records

    @records.setter
    def records(self, value: RecordBuffer) -> None:
        self.recorder = Recorder(self.measure, value)

    # ================================================================== user API: stages
    def set_suction(self, suction: float) -> float:
        """Set matric suction ``s`` (kPa); returns the resulting ``P_s`` (N).

        ``P_s = pi^2 R_m^2 (1 + e) sigma_0(s) / 2`` (Eq. 4 inverted) with the hyperbolic
        ``sigma_0(s) = s / (a + b s)`` at the specimen's current void ratio.
        """
        self._apply_suction(stages.check("set_suction", "suction", suction))
        self._begin("set_suction")
        self._record(end=True, reason="set")
        self._autosave()
        return self.sim.p_s

    def set_adhesion(self, p_s: float) -> None:
        """Set the adhesive force ``P_s`` (N) directly (the paper's mode; suction becomes NaN)."""
        self.sim.p_s = stages.check("set_adhesion", "p_s", p_s, "P_s")
        self.suction = math.nan
        self._begin("set_adhesion")
        self._record(end=True, reason="set")
        self._autosave()

    @_stepping
    def compress(self, p: float, duration: float | str | None = None, inertial_number: float | None = None) -> None:
        """Isotropic compression (or unloading) to net stress ``p`` (kPa), held to equilibrium or
        for ``duration`` s (default the cell's ``stage_duration``).

        With ``inertial_number`` ``I`` the stage is strain-controlled instead (docs/physics.md,
        "Constant-rate loading"): both axes compress at the constant rate
        ``eps_dot = I sqrt(p / rho) / d_mean`` (:meth:`constant_rate`: the inertial number
        ``I = eps_dot d sqrt(rho / p)`` of GDR MiDi 2004 and da Cruz et al. 2005, taken at the target
        stress, ``rho`` the scaled particle density) until the servo's reading of the mean stress,
        averaged over the last ``RATE_WINDOW_STEPS`` steps (the contact stress of a loose assembly
        spikes at each collision), reaches ``p``. The stage ends there (``end_reason``
        ``stress``), not at rest: its state holds the dynamic stress of the loading, and a later
        stage holds ``p``.
        """
        p = stages.check("compress", "p", p)
        if inertial_number is not None:
            yield from self._compress_at_rate(p, duration, inertial_number)
            return
        hold = self._hold_time(duration)
        self.target = {"sigma1": p, "sigma3": p}
        self._begin("compress")
        reason = yield from self._servo_to_target(f"compress to p = {p:g} kPa", hold)
        self._end(reason)

    def constant_rate(self, p: float, inertial_number: float) -> float:
        """The strain rate (1/s) of inertial number ``I`` at mean stress ``p`` (kPa):
        ``eps_dot = I sqrt(p / rho) / d_mean`` (GDR MiDi 2004; da Cruz et al. 2005), ``rho`` the
        particle density times ``Fidelity.mass_scale``, ``d_mean`` the mean diameter."""
        rho = self.sim.mass_scale * self.material.density
        return inertial_number * math.sqrt(p * 1e3 / rho) / self.geometry.d_mean

    def _compress_at_rate(self, p: float, duration, inertial_number: float):
        """The constant-rate branch of :meth:`compress` (its docstring)."""
        if duration is not None:
            raise bounds.InputError(f"duration = {duration!r} with inertial_number = {inertial_number!r}: a "
                                    "constant-rate stage ends when it reaches its stress; hold it in a later stage")
        inertial_number = stages.check("compress", "inertial_number", inertial_number)
        rate = self.constant_rate(p, inertial_number)
        self.target = {"sigma1": p, "sigma3": p}
        self._begin("compress")
        size = max(1, RATE_WINDOW_STEPS // self.fidelity.servo_interval)
        what = f"compress to p = {p:g} kPa at I = {inertial_number:g}"
        if self._compiles():
            reason = yield from self._run_compiled(what, self.servo.rate_loop(self.sim, p, rate, size))
        else:
            window = servo.RunningMean(size)

            def reached():
                return "stress" if window.add(0.5 * sum(self._servo_reading())) >= p else None
            reason = yield from self._run(what, axial_rate=None, lateral=None, stop=reached, isotropic_rate=rate)
        self._end(reason)

    @_stepping
    def load(self, sigma1: float, sigma3: float, duration: float | str | None = None) -> None:
        """Servo to the net stresses ``sigma1`` (axial) and ``sigma3`` (lateral), in kPa, and hold
        (to equilibrium or for ``duration`` s, as :meth:`compress`).

        The general stress-controlled stage (``compress`` and ``hold`` are special cases); the
        Gymnasium env applies its stress increments through it.
        """
        s1, s3 = stages.check("load", "sigma1", sigma1), stages.check("load", "sigma3", sigma3)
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
        stress_ratio = stages.check("hold", "stress_ratio", stress_ratio)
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
        if increments is not None and rate is not None:   # the programme checker refuses the same pair
            raise bounds.InputError(f"wet(increments = {increments!r}, rate = {rate!r}): give either increments "
                                    "or a rate, not both")
        if increments is not None:
            increments = stages.check("wet", "increments", increments)
        if rate is not None:
            rate = stages.STAGES["wet"].param("rate_kPa_per_s" if suction_mode else "rate_N_per_s").check(rate)
        self._need_stress_state("wet")
        hold = self._hold_time(duration)
        start = self.suction if suction_mode else self.sim.p_s
        self._begin("wet")
        self.recorder.snapshot("start:wet")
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
        target, e.g. 98 kPa); ``constant_volume`` (undrained in the DEM sense) slaves the lateral
        strain to the axial one so that ``eps_v = eps1 + eps3`` stays at its value at the stage's
        start (``servo.slaved_width``) while the stresses go where the specimen takes them.
        ``strain_rate`` (1/s) defaults to the inertial-number cap at the current ``p``.
        """
        axial_strain = stages.check("shear", "axial_strain", axial_strain)
        if strain_rate is not None:
            strain_rate = stages.check("shear", "strain_rate", strain_rate)
        self._need_stress_state("shear")
        if path not in stages.SHEAR_PATHS:
            raise ValueError(f"path = {path!r}: must be one of {tuple(stages.SHEAR_PATHS)}")
        _refuse_other_path_stress(path, p, sigma3)
        p_now = 0.5 * (self.target["sigma1"] + self.target["sigma3"])
        p_hold = stages.check("shear", "p", p) if p is not None else p_now
        s3_hold = stages.check("shear", "sigma3", sigma3) if sigma3 is not None else self.target["sigma3"]
        rate = strain_rate or servo.max_strain_rate(self.fidelity.inertial_number, p_hold * 1e3,
                                                    self.sim.mass_scale * self.material.density,
                                                    self.geometry.d_mean)
        self._begin("shear")
        eps_end = self.measure.strains()[0] + axial_strain
        lateral = {"p": ("p", p_hold), "sigma3": ("sigma3", s3_hold),
                   "epsv": ("epsv", (sum(self.measure.strains()), self.geometry.width0, self.geometry.height0))
                   }[stages.SHEAR_PATHS[path]]
        yield from self._run(f"shear on {path} to axial strain +{axial_strain:g}", axial_rate=rate,
                             lateral=lateral, stop=lambda: "strain" if self.measure.strains()[0] >= eps_end else None,
                             progress_total=axial_strain,
                             progress_value=lambda: axial_strain - (eps_end - self.measure.strains()[0]))
        s1, s3 = self.measure.stresses()
        self.target = {"sigma1": s1, "sigma3": s3}
        self._end("strain")

    def stage_steps(self, name: str, **kwargs):
        """The stage ``name`` (e.g. ``"compress"``) as a generator of step requests.

        Each ``next()``/``send(None)`` returns the number of DEM steps to run on ``self.sim``
        before resuming; a driver that runs many cells' steps in one batched call uses this.
        A :class:`~dem_lab.core.SimulationError` from those steps goes back in with ``throw``.
        """
        method = getattr(type(self), stages.kind(name).name)
        if hasattr(method, "steps"):
            return method.steps(self, **kwargs)
        return _no_steps(method, self, kwargs)

    def _drive(self, steps):
        """Run a stage generator on this cell's own simulation; return the stage's value
        (``batch.drive``, the one stage driver)."""
        return batch.drive(self, steps)

    # ================================================================== results and files
    @property
    def results(self) -> xr.Dataset:
        """Every record so far as an ``xarray.Dataset`` (docs/results.md)."""
        return self.records.dataset(self.sim.radius, result_attrs(self))

    def save(self, path) -> None:
        """Write results plus the full state (atomic); :meth:`restore` continues bit-identically
        (``persistence``)."""
        persistence.save_cell(self, path)

    @classmethod
    def restore(cls, path, autosave=None, progress: bool | None = None, threads: int | None = None,
                on_record=None, every_n_steps=None) -> TriaxialCell:
        """Rebuild a cell saved by :meth:`save`; it continues exactly as the original would (on any
        ``threads``: a performance setting, not saved). Hooks are not saved (functions cannot be):
        pass ``on_record`` and ``every_n_steps`` again; ``every_n_steps`` then runs at the steps
        it would have run at in the original cell."""
        return persistence.restore_cell(cls, path, autosave=autosave, progress=progress, threads=threads,
                                        on_record=on_record, every_n_steps=every_n_steps)


    def bonding_stress(self) -> float:
        """Seed Eq. 4 bonding stress (kPa) of the current ``P_s`` at the current void ratio."""
        return bonding_stress(self.sim.p_s, self.r_m, self.measure.void_ratio())
