"""The stage machinery of the cell (``TriaxialCell`` inherits it): a stage's beginning and end, its hold
time, the servo loop every stepping stage runs, the records and the user hooks, and the errors a stage
raises (``cell/triaxial.py``'s module docstring: stage control, hooks).
"""

from __future__ import annotations

import functools
import math
import os

from tqdm.auto import tqdm

from .. import stages
from ..bounds import EQUILIBRIUM, check_duration
from ..core import SimulationError
from ..core.servo_loop import OUT_CAP, OUT_STOP
from . import equilibrium
from .hooks import cell_view, hook_name

PATHS = stages.HOLD_PATHS


class StageError(RuntimeError):
    """A stage could not reach its target (or the DEM failed); the records so far are kept."""


class HookError(StageError):
    """A user hook raised; the stage stopped there with the records so far kept.

    ``hook`` is ``"on_record"`` or ``"every_n_steps"``, ``step`` the DEM step count at which it
    raised; the hook's own exception is the ``__cause__``.
    """

    def __init__(self, message: str, hook: str, step: int):
        super().__init__(message)
        self.hook = hook
        self.step = step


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


class StageLoop:
    """The stage machinery of :class:`~dem_lab.cell.TriaxialCell` (module docstring); it works on the
    cell's ``sim``, ``measure``, ``servo``, ``recorder``, ``target`` and ``fidelity``.

    ``compiled_loop``: stress control to a target (``_servo_to_target``) and constant-rate isotropic
    compression run in the compiled servo loop (``core.servo_loop``, bit-identical to the Python loop
    :meth:`_run`, which stays the reference and runs every other stage: strain-controlled shear, a
    release at a rate, ``track_void_ratio``, a sheared periodic cell); False (or the environment
    variable ``DEM_LAB_STAGE_LOOP=python`` at import) runs them on the Python loop.
    """

    compiled_loop = os.environ.get("DEM_LAB_STAGE_LOOP", "compiled") != "python"

    # ================================================================== internals
    def _need_stress_state(self, stage: str) -> None:
        if self.target["sigma1"] <= 0.0 or self.target["sigma3"] <= 0.0:
            raise ValueError(f"{stage}: no stress state to hold yet (target sigma1 = {self.target['sigma1']} kPa, "
                             f"sigma3 = {self.target['sigma3']} kPa); call compress(p) first")

    def _path_targets(self, path, ratio, p, sigma3):
        if path == "constant_p":
            p = stages.check("hold", "p", p) if p is not None else 0.5 * (self.target["sigma1"] + self.target["sigma3"])
            return 2.0 * p * ratio / (1.0 + ratio), 2.0 * p / (1.0 + ratio)
        if path == "constant_sigma3":
            s3 = stages.check("hold", "sigma3", sigma3) if sigma3 is not None else self.target["sigma3"]
            return ratio * s3, s3
        raise ValueError(f"path = {path!r}: must be one of {PATHS}")

    def _apply_suction(self, s: float) -> None:
        self.suction = s
        self.sim.p_s = self.suction_model.adhesive_force(s, self.r_m, self.measure.void_ratio())

    def _set_release_level(self, suction_mode: bool, level: float) -> None:
        if suction_mode:
            self._apply_suction(level)
        else:
            self.sim.p_s = level

    def _begin(self, kind: str) -> None:
        self.stage_index += 1
        self._stage = kind
        self.servo.reset()

    def _end(self, reason: str, snapshot_label: str | None = None) -> None:
        self._record(end=True, reason=reason)
        self.recorder.snapshot(snapshot_label or f"end:{self._stage}")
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
        target within ``Fidelity.stress_tol``; returns the end reason: ``duration_off_target`` when
        the stresses have left the tolerance by the end of the hold."""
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
                if self.sim.time - reached[0] < hold - 0.5 * self.sim.dt:
                    return None
                # held for the duration: at the target still, or say that it is not (a failing specimen)
                return "duration" if self._stresses_at_target() else "duration_off_target"
        if until is None and self._compiles():
            return (yield from self._run_compiled(what, self.servo.compiled_loop(self.sim, self.target, hold)))
        return (yield from self._run(what, axial_rate=None, lateral=("sigma3", self.target["sigma3"]), stop=done))

    def _compiles(self) -> bool:
        """Whether this stage may run in the compiled servo loop: it is on, the suction is not re-applied
        every interval (``track_void_ratio``, Python only) and the servo's boundary compiles."""
        return (self.compiled_loop and not (self.track_void_ratio and math.isfinite(self.suction))
                and self.servo.compiles(self.sim))

    def _run_compiled(self, what, loop):
        """:meth:`_run` in the compiled servo loop ``loop`` (``core.servo_loop.ServoLoop``: stress control of
        ``_servo_to_target``, or a constant-rate compression): the generator yields the loop (a step
        request the driver runs, ``batch.advance_all``), which returns when a record or a hook is due or
        the stage ends; the records, hooks and errors are the Python loop's."""
        f, sim = self.fidelity, self.sim
        next_record = sim.step_count + f.record_interval
        bar = tqdm(desc=what, disable=not self.progress, leave=False, unit="step")
        try:
            while True:
                # an every-n-steps hook is tested after each interval, as on the Python loop
                loop.due = sim.step_count + 1 if self.hooks.every_fn is not None else next_record
                steps = sim.step_count
                try:
                    yield loop
                except SimulationError as exc:
                    self.servo.v_integral = loop.v_integral
                    self._fail(what, exc)
                self.servo.v_integral = loop.v_integral
                self._reading = (sim.step_count, float(loop.read[0]), float(loop.read[1]))
                if loop.outcome == OUT_STOP:
                    break
                if loop.outcome == OUT_CAP:
                    self._step_limit(what, *self._reading[1:])
                if sim.step_count >= next_record:
                    self._record()
                    next_record += f.record_interval
                if self.hooks.every_due(sim.step_count):
                    self._call_hook("every_n_steps", self.hooks.every_fn)
                bar.update(sim.step_count - steps)
        finally:
            bar.close()
        self.servo.stop(sim)
        return loop.reason

    def _run(self, what, axial_rate, lateral, stop, progress_total=None, progress_value=None, isotropic_rate=None):
        """The servo loop of every stage, as a generator: it yields the number of DEM steps to run
        next and the driver (:meth:`_drive`, or a batched driver) runs them on ``self.sim``.
        ``stop()`` returns the end reason (or None to go on); the loop returns it. With
        ``isotropic_rate`` (1/s) both axes strain at that rate instead of the servo law."""
        f, sim = self.fidelity, self.sim
        steps0 = sim.step_count
        reason = None
        next_record = steps0 + f.record_interval
        bar = tqdm(total=progress_total, desc=what, disable=not self.progress, leave=False,
                   unit="strain" if progress_total else "step")
        try:
            while True:
                s1, s3 = self.measure.servo_stresses()
                self._reading = (sim.step_count, s1, s3)  # for stop() at this same step
                if sim.step_count > steps0:
                    reason = stop()
                    if reason:
                        break
                if sim.step_count - steps0 >= f.max_stage_steps:
                    self._step_limit(what, s1, s3)
                if self.track_void_ratio and math.isfinite(self.suction):
                    self._apply_suction(self.suction)
                if isotropic_rate is None:
                    self.servo.update(sim, s1, s3, self.target["sigma1"], axial_rate, lateral)
                else:
                    self.servo.strain_isotropic(sim, isotropic_rate)
                try:
                    yield f.servo_interval
                except SimulationError as exc:
                    self._fail(what, exc)
                if sim.step_count >= next_record:
                    self._record()
                    next_record += f.record_interval
                if self.hooks.every_due(sim.step_count):
                    self._call_hook("every_n_steps", self.hooks.every_fn)
                if progress_value is not None:
                    bar.n = min(progress_value(), progress_total)
                    bar.refresh()
                else:
                    bar.update(f.servo_interval)
        finally:
            bar.close()
        self.servo.stop(sim)
        return reason

    def _step_limit(self, what, s1: float, s3: float):
        """End the stage at ``Fidelity.max_stage_steps`` (the reading ``(s1, s3)`` in kPa): record, close
        the records with ``step_limit``, autosave and raise :class:`StageError`."""
        f = self.fidelity
        self._record()
        self.records.close_stage(self.stage_index, "step_limit")
        if self.autosave:
            self.save(self.autosave)
        raise StageError(
            f"stage {self.stage_index} ({self._stage}: {what}) did not reach its target within "
            f"{f.max_stage_steps} steps: target sigma1 = {self.target['sigma1']:.4g} kPa, "
            f"sigma3 = {self.target['sigma3']:.4g} kPa; reached sigma1 = {s1:.4g} kPa, "
            f"sigma3 = {s3:.4g} kPa, unbalanced force = {self.measure.unbalanced():.3g} "
            f"(tolerances: stress {f.stress_tol:g}, unbalanced {f.unbalanced_tol:g})")

    def _fail(self, what, exc: SimulationError):
        """The DEM failed (``exc``): close the records with ``failed``, autosave and raise :class:`StageError`."""
        self.records.close_stage(self.stage_index, "failed")
        if self.autosave:
            self.save(self.autosave)
        raise StageError(f"stage {self.stage_index} ({self._stage}: {what}) failed at step "
                         f"{exc.step}, disc {exc.particle}: {exc}") from exc

    def _servo_reading(self):
        """``(sigma1, sigma3)`` (kPa): the servo loop's reading if taken at this step, else a new one."""
        step, s1, s3 = self._reading
        return (s1, s3) if step == self.sim.step_count else self.measure.servo_stresses()

    def _stresses_at_target(self) -> bool:
        """The servo's reading (elastic wall stresses) within ``stress_tol`` of the target."""
        return equilibrium.stresses_at_target(*self._servo_reading(), self.target, self.fidelity.stress_tol)

    def _at_equilibrium(self) -> bool:
        return equilibrium.at_equilibrium(self.measure, *self._servo_reading(), self.target, self.fidelity)

    def _record(self, end: bool = False, reason: str = "") -> None:
        if end and reason not in stages.STAGES[self._stage].ends:   # the registry lists every end reason
            raise RuntimeError(f"stage {self._stage} ended with {reason!r}, not one of the end reasons "
                               f"dem_lab/stages.py declares for it: {stages.STAGES[self._stage].ends}")
        self.recorder.record(self._stage, self.stage_index, self.suction, end, reason)
        if self.hooks.on_record is not None:
            self._call_hook("on_record", self.hooks.on_record)

    def _call_hook(self, which: str, fn) -> None:
        """Call a user hook with the cell's view; if it raises, stop the stage: close its records with
        ``hook_error`` (a stage already closed keeps its reason), write ``autosave`` and raise
        :class:`HookError`."""
        view = cell_view(self)
        try:
            fn(view)
        except Exception as exc:
            step = self.sim.step_count
            self.records.close_stage(self.stage_index, "hook_error")
            self._autosave()
            raise HookError(f"{which} hook {hook_name(fn)} raised {type(exc).__name__}: {exc} at step {step} "
                            f"(t = {self.sim.time:.6g} s) in stage {self.stage_index} ({self._stage}); the stage "
                            f"stopped there, the cell's {len(self.records)} records so far are kept",
                            which, step) from exc
