"""One specimen's episode: reset from the specimen library, env steps as cell stages, rewards.

The adapter between Gymnasium and :class:`~dem_lab.cell.TriaxialCell` shared by the single and
the vector env. An env step is the stage sequence ``set_suction(s)`` (only when the suction
changes) then ``load(sigma1, sigma3)`` to equilibrium, handed out as one generator of step
requests (``TriaxialCell.stage_steps``) so that :func:`~dem_lab.cell.batch.drive_batch` can run
many specimens together. All physics is the cell's; this module only reads its records.

An interlock, as on a lab cell's controller, refuses a command whose principal stress ratio is at
or beyond ``failure_ratio``: the episode ends as a failure without running the DEM (the servo
could only chase such a state until the step cap).

Initial states (specimen + suction + first compression) are cached per process as pickled
cells, so a reset after the first costs an unpickle; the copy is bit-identical to a fresh build.
"""

from __future__ import annotations

import math
import pickle
from collections import OrderedDict

import numpy as np

from ..cell import StageError, TriaxialCell
from ..core import SimulationError
from ..specimen import Specimen
from . import render, spaces
from .tasks import StepState

#: what a step may raise from the cell and still end as ``terminated`` with ``info["error"]``
CELL_ERRORS = (StageError, SimulationError, ValueError, ArithmeticError)
_INITIAL: OrderedDict = OrderedDict()
_INITIAL_CACHE_SIZE = 64
_POOLS_CHECKED: set = set()


def _specimen(n: int, seed: int, boundary: str) -> Specimen:
    try:
        return Specimen.paper(n=n, seed=seed, boundary=boundary)
    except RuntimeError as exc:
        raise ValueError(f"specimen seed {seed} with n = {n} ({boundary}): the specimen library cannot generate it "
                         f"({exc}); choose other specimen_seeds") from exc


def check_pool(n: int, seeds, boundary: str) -> None:
    """Make sure every specimen of the pool exists (once per process), so that a bad seed is named at
    the first reset and never surfaces inside a vector env's autoreset."""
    if (n, tuple(seeds), boundary) not in _POOLS_CHECKED:
        for seed in seeds:
            _specimen(n, seed, boundary)
        _POOLS_CHECKED.add((n, tuple(seeds), boundary))


def initial_cell(config, n: int, seed: int, sigma1: float, sigma3: float, suction: float) -> TriaxialCell:
    """A fresh copy of the cell at the initial state: bonded first, then loaded.

    Suction (hence ``P_s``) is applied to the specimen as generated, before the first compression:
    only then does an open, bonded structure form that can collapse on wetting (docs/physics.md,
    "Specimen"; seed section 3.2).
    """
    key = (config.boundary, n, seed, sigma1, sigma3, suction, config.cell_fidelity(reset=True),
           config.cell_fidelity())
    blob = _INITIAL.get(key)
    if blob is None:
        cell = TriaxialCell(_specimen(n, seed, config.boundary), fidelity=config.cell_fidelity(reset=True),
                            progress=False)
        cell.set_suction(suction)
        cell.compress(min(sigma1, sigma3))
        if sigma1 != sigma3:
            cell.load(sigma1, sigma3)
        cell.fidelity = config.cell_fidelity()
        blob = pickle.dumps(cell, protocol=pickle.HIGHEST_PROTOCOL)
        _INITIAL[key] = blob
        while len(_INITIAL) > _INITIAL_CACHE_SIZE:
            _INITIAL.popitem(last=False)
    else:
        _INITIAL.move_to_end(key)
    return pickle.loads(blob)


def last_record(cell: TriaxialCell) -> dict:
    """The cell's latest record (docs/results.md names); cheaper than building ``cell.results``."""
    return cell.records.rows[-1]


def _no_stages():
    """An env step that runs nothing (the interlock refused the command)."""
    return
    yield


class SpecimenEpisode:
    """Episode state of one specimen (used by ``WettingPathEnv`` and ``WettingPathVectorEnv``)."""

    def __init__(self, config, task):
        self.config, self.task = config, task
        self.n_bins = config.cell_fidelity().n_angle_bins
        self.observation_space = spaces.observation_space(self.n_bins)
        self.cell = None
        self.done = True
        self.refused = None   # why the last reset was refused (None: it was not)

    # -- reset -------------------------------------------------------------------------------
    def reset(self, rng, options=None):
        """Draw a specimen seed with ``rng`` and build the initial state; returns ``(obs, info)``.
        A refused reset ends the episode: :meth:`check_started` then says so until a reset succeeds."""
        try:
            return self._reset(rng, options)
        except Exception as exc:
            self.refuse(exc)
            raise

    def refuse(self, exc: BaseException) -> None:
        """A reset was refused with ``exc``: the episode has ended and ``step`` says why."""
        self.done, self.refused = True, f"{type(exc).__name__}: {exc}"

    def check_started(self) -> None:
        """RuntimeError unless a reset has started an episode (the last one not refused)."""
        if self.refused is not None:
            raise RuntimeError(f"call reset() before step(): the last reset() was refused ({self.refused})")
        if self.cell is None:
            raise RuntimeError("call reset() before step()")

    def _reset(self, rng, options):
        cfg = self.config
        init = cfg.initial_state(options)
        seeds = cfg.specimen_seeds
        check_pool(init["n"], seeds, cfg.boundary)
        seed = init["specimen_seed"] if "specimen_seed" in init else seeds[int(rng.integers(len(seeds)))]
        self.cell = initial_cell(cfg, init["n"], seed, init["sigma1"], init["sigma3"], init["suction"])
        self.steps = 0
        self.collapse_strain = 0.0
        self.done, self.refused = False, None
        self.state = self._state(wet_strain=0.0)
        obs, replaced = self.observe()
        self.last = (obs, 0.0, False, False)
        return obs, {"specimen_seed": int(seed), "n": init["n"], **self._targets(), "nan_replaced": bool(replaced)}

    # -- one env step: begin (stage generator), driven elsewhere, end ------------------------------
    def begin(self, action):
        """Apply the action's increments; return the generator of the step's cell stages."""
        cfg, cell = self.config, self.cell
        a, clipped = spaces.clip_action(action)
        s1, s3, s, limited = spaces.command(a, cfg, cell.target["sigma1"], cell.target["sigma3"], cell.suction)
        ratio = max(s1 / s3, s3 / s1)
        self._pending = {"action_clipped": clipped, "stress_limited": limited, "record": last_record(cell),
                         "suction": cell.suction, "step0": cell.sim.step_count, "command": (s1, s3, s),
                         "interlock": ratio >= cfg.failure_ratio}
        if self._pending["interlock"]:
            return _no_stages()
        return self._stages(s1, s3, s)

    def _stages(self, sigma1, sigma3, suction):
        cell = self.cell
        if suction != cell.suction:
            yield from cell.stage_steps("set_suction", suction=suction)
        yield from cell.stage_steps("load", sigma1=sigma1, sigma3=sigma3)

    def end(self, outcome):
        """Finish the step given the driver's outcome (None or the exception that ended the stage).

        Returns ``(obs, reward, terminated, False, info)``: truncation by the step budget is the
        env's (``TimeLimit`` for the single env, ``max_episode_steps`` of the vector env).
        """
        cell, pend = self.cell, self._pending
        error = outcome if isinstance(outcome, BaseException) else None
        if error is not None and not isinstance(error, CELL_ERRORS):
            raise error
        self.steps += 1
        rec, rec0 = last_record(cell), pend["record"]
        dv = rec["epsv"] - rec0["epsv"]
        wet = dv if cell.suction < pend["suction"] and math.isfinite(dv) else 0.0
        self.collapse_strain += max(wet, 0.0)
        before, self.state = self.state, self._state(wet)
        failure = "stress ratio (commanded)" if pend["interlock"] else self._failure(rec, error)
        reward, success = self.task.reward(before, self.state, failed=bool(failure))
        if not math.isfinite(reward):
            reward, failure = -self.task.failure_penalty, failure or "non-finite reward"
        terminated = bool(success or failure)
        obs, replaced = self.observe()
        info = {"action_clipped": pend["action_clipped"], "stress_limited": pend["stress_limited"],
                **self._targets(), "dem_steps": int(cell.sim.step_count - pend["step0"]),
                "wet_strain": float(wet), "collapse_strain": float(self.collapse_strain),
                "is_success": bool(success), "nan_replaced": bool(replaced)}
        if replaced:
            info["nan_fields"] = ",".join(replaced)
        if failure:
            info["failure"] = failure
            info["command"] = np.array(pend["command"])
        if error is not None:
            info["error"] = f"{type(error).__name__}: {error}"
        self.done = terminated
        self.last = (obs, 0.0, terminated, False)
        return obs, reward, terminated, False, info

    def _failure(self, rec, error) -> str:
        cfg = self.config
        if error is not None:
            return "cell error"
        ratio = rec["stress_ratio"]
        if not (math.isfinite(ratio) and 1.0 / cfg.failure_ratio < ratio < cfg.failure_ratio):
            return "stress ratio"
        if not (abs(rec["eps1"]) <= cfg.strain_limit and abs(rec["eps3"]) <= cfg.strain_limit):
            return "strain limit"
        return ""

    # -- views ---------------------------------------------------------------------------------
    def _state(self, wet_strain) -> StepState:
        cell = self.cell
        return StepState(cell.target["sigma1"], cell.target["sigma3"], cell.suction, last_record(cell)["e"],
                         wet_strain)

    def _targets(self) -> dict:
        t = self.cell.target
        return {"sigma1_target": float(t["sigma1"]), "sigma3_target": float(t["sigma3"]),
                "suction": float(self.cell.suction)}

    def observe(self):
        goal = (self.task.goal_sigma1, self.task.goal_sigma3, self.task.goal_e)
        return spaces.make_observation(last_record(self.cell), self.cell.target, goal, self.observation_space)

    def render(self):
        """RGB frame of the latest snapshot (end of the last completed stage)."""
        return render.draw_specimen(self.cell.records.snapshots[-1], self.cell.sim.radius, self.config.render_px,
                                    title=f"step {self.steps}  s = {self.cell.suction:.0f} kPa",
                                    boundary=self.cell.specimen.bounded_by)
