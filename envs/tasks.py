"""Tasks of the wetting-path environment: the engineering question an episode answers and its reward.

Every task pays, per env step,

    r = Phi(after) - Phi(before) - task_cost - STEP_COST + SUCCESS_BONUS [goal reached]
        - failure_penalty [specimen failed or the cell could not hold the state]

(``failure_penalty`` = ``FAILURE_PENALTY`` unless the task says otherwise)

with ``Phi`` a task potential (potential-based shaping, Ng et al. 1999: it guides without
changing which paths are best). Stresses in ``Phi`` are the commanded net stresses the cell
holds (kPa), whose measured values agree within the fidelity's stress tolerance.

* ``min_collapse`` - a fill or foundation soil will end at the net stress ``(goal_sigma1,
  goal_sigma3)`` and fully wetted (``s = 0``). Along which loading/wetting path is the collapse
  (volumetric strain accumulated during wetting, seed section 3.2 and Figs. 6b, 9) least?
  ``Phi = -(d_stress + s / s_ref)``; ``task_cost = 100 max(d eps_v, 0)`` (percent of
  contractive volumetric strain in each step that lowers the suction). Success: ``s = 0`` and
  at the goal stress.
* ``target_void_ratio`` - reach the void ratio ``goal_e`` at the net stress ``(goal_sigma1,
  goal_sigma3)`` by any combination of loading and (partial) wetting, as when a fill is
  compacted to a specified density. ``Phi = -(d_stress + |e - goal_e| / 0.01)``; no task cost.
  Success: at the goal stress and ``|e - goal_e| <= e_tol``.
* ``avoid_failure`` - a slope or backfill element must end at a high principal stress ratio
  (default ``(270, 100)`` kPa, 2.7, near the peak of the saturated specimen) fully wetted.
  Wetting at a high stress ratio can fail the soil (seed section 3.3, Fig. 9: wetting during
  shear); in which order of loading and wetting does it get there intact? ``Phi`` as
  ``min_collapse``, no task cost, success as ``min_collapse``, and a failure (stress ratio or
  strain limit, or the cell unable to hold the state) costs ``AVOID_FAILURE_PENALTY = 5``: more
  than any path's shaping, so an agent learns to avoid it first. Near the peak the usual failure
  is the last: no equilibrium within ``max_dem_steps`` while the specimen keeps straining
  (scripted paths at 150 walled discs, 2026-12-14: ``wet_first`` reached 270/100 kPa wetted on 2 of 3
  specimens, ``load_first`` on 2 of 3 at 270 kPa but none at 240 or 290 kPa; which path works
  depends on the specimen, which is the question).

``d_stress = (|sigma1 - g1| / g1 + |sigma3 - g3| / g3) / 2``; "at the goal stress" means both
relative errors are within ``goal_tol``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

STEP_COST = 0.01
SUCCESS_BONUS = 1.0
FAILURE_PENALTY = 1.0
AVOID_FAILURE_PENALTY = 5.0
E_SCALE = 0.01  # void ratio error worth one unit of potential
# Void ratios a rigid bidisperse disc assembly can reach: the densest random packing of the
# paper's grading is near e = 0.17 (no crushing: seed section 3, rigid particles), and the env never
# loosens a specimen beyond its as-generated e0 = 0.262 on purpose.
E_RANGE = (0.17, 0.262)


@dataclass(frozen=True)
class StepState:
    """What a task sees after an env step (stresses kPa, suction kPa)."""

    sigma1: float      # commanded axial net stress the cell holds
    sigma3: float      # commanded lateral net stress
    suction: float
    e: float           # void ratio
    wet_strain: float  # volumetric strain of this step if it lowered the suction, else 0


class Task:
    """Base class: goal stresses, shaping potential, success test and reward."""

    name = ""
    default_goal = (100.0, 100.0)
    failure_penalty = FAILURE_PENALTY

    def __init__(self, config):
        g1 = config.goal_sigma1 if config.goal_sigma1 is not None else self.default_goal[0]
        g3 = config.goal_sigma3 if config.goal_sigma3 is not None else self.default_goal[1]
        for label, g in (("goal_sigma1", g1), ("goal_sigma3", g3)):
            if not (isinstance(g, (int, float)) and math.isfinite(g) and config.stress_min <= g <= config.stress_max):
                raise ValueError(f"{label} = {g!r} kPa: impossible target, must be within the commanded stress range "
                                 f"[stress_min, stress_max] = [{config.stress_min:g}, {config.stress_max:g}] kPa")
        ratio = max(g1 / g3, g3 / g1)
        if ratio >= config.failure_ratio:
            raise ValueError(f"goal_sigma1 = {g1:g}, goal_sigma3 = {g3:g} kPa: impossible target, stress ratio "
                             f"{ratio:.3g} is at or beyond failure_ratio = {config.failure_ratio:g}")
        self.goal_sigma1, self.goal_sigma3 = float(g1), float(g3)
        self.goal_e = math.nan
        self.goal_tol = config.goal_tol

    def stress_distance(self, st: StepState) -> float:
        return 0.5 * (abs(st.sigma1 - self.goal_sigma1) / self.goal_sigma1
                      + abs(st.sigma3 - self.goal_sigma3) / self.goal_sigma3)

    def at_goal_stress(self, st: StepState) -> bool:
        return (abs(st.sigma1 - self.goal_sigma1) <= self.goal_tol * self.goal_sigma1
                and abs(st.sigma3 - self.goal_sigma3) <= self.goal_tol * self.goal_sigma3)

    def potential(self, st: StepState) -> float:
        raise NotImplementedError

    def success(self, st: StepState) -> bool:
        raise NotImplementedError

    def task_cost(self, st: StepState) -> float:
        return 0.0

    def reward(self, before: StepState, after: StepState, failed: bool) -> tuple[float, bool]:
        """``(reward, success)`` of one env step (module docstring)."""
        ok = not failed and self.success(after)
        r = self.potential(after) - self.potential(before) - self.task_cost(after) - STEP_COST
        r += SUCCESS_BONUS if ok else 0.0
        r -= self.failure_penalty if failed else 0.0
        return float(r), bool(ok)


class MinCollapse(Task):
    """Reach the goal net stress fully wetted with the least collapse (module docstring)."""

    name = "min_collapse"
    default_goal = (150.0, 100.0)

    def __init__(self, config):
        super().__init__(config)
        if config.goal_e is not None:
            raise ValueError(f"goal_e = {config.goal_e!r}: the {self.name} task has no void ratio goal "
                             "(use task='target_void_ratio')")
        self.s_ref = max(config.initial_suction, config.max_dsuction)  # kPa

    def potential(self, st):
        return -(self.stress_distance(st) + st.suction / self.s_ref)

    def task_cost(self, st):
        return 100.0 * max(st.wet_strain, 0.0)

    def success(self, st):
        return st.suction == 0.0 and self.at_goal_stress(st)


class TargetVoidRatio(Task):
    """Reach ``goal_e`` at the goal net stress (module docstring)."""

    name = "target_void_ratio"
    default_goal = (150.0, 100.0)
    #: default ``goal_e`` per boundary: between the void ratios of the default specimens at the goal
    #: stress before and after full wetting (docs/envs.md: 0.227-0.257 before, 0.212-0.246 after
    #: in the 100-disc periodic cell; the walled 150-disc specimens stay looser)
    default_e = {"periodic": 0.235, "walls": 0.258}

    def __init__(self, config):
        super().__init__(config)
        e = config.goal_e if config.goal_e is not None else self.default_e[config.boundary]
        if not (isinstance(e, (int, float)) and math.isfinite(e) and E_RANGE[0] <= e <= E_RANGE[1]):
            raise ValueError(f"goal_e = {e!r}: impossible target void ratio, must be in [{E_RANGE[0]}, {E_RANGE[1]}] "
                             "(densest random packing of rigid discs .. the specimen as generated)")
        self.goal_e = float(e)
        self.e_tol = config.e_tol

    def potential(self, st):
        return -(self.stress_distance(st) + abs(st.e - self.goal_e) / E_SCALE)

    def success(self, st):
        return self.at_goal_stress(st) and abs(st.e - self.goal_e) <= self.e_tol


class AvoidFailure(MinCollapse):
    """Reach a high goal stress ratio fully wetted without failing (module docstring)."""

    name = "avoid_failure"
    default_goal = (270.0, 100.0)
    failure_penalty = AVOID_FAILURE_PENALTY

    def task_cost(self, st):
        return 0.0


TASKS = {cls.name: cls for cls in (MinCollapse, TargetVoidRatio, AvoidFailure)}


def make_task(config) -> Task:
    """The task named by ``config.task``; unknown names raise ``ValueError`` listing the known ones."""
    try:
        cls = TASKS[config.task]
    except (KeyError, TypeError):
        raise ValueError(f"task = {config.task!r}: unknown task, must be one of {tuple(TASKS)}") from None
    return cls(config)
