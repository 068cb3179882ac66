"""Scripted baselines for ``dem_lab/WettingPath-v0``: what a lab technician would do.

``ScriptedPolicy(env, order)`` acts from the observation alone (commanded stresses, suction,
void ratio and goal are all observed), in full-size increments:

* ``min_collapse``: ``order="load_first"`` (the classical collapse test, seed section 3.2: load
  to the goal net stress, then wet at constant stress), ``order="wet_first"`` (wet the
  specimen at its initial low stress, then load) or ``order="surcharge_first"`` (pre-loading:
  load to ``surcharge`` times the goal stresses, beyond the bonded yield of the loading path,
  wet there, then unload to the goal);
* ``target_void_ratio``: load to the goal stress, then lower the suction in steps of
  ``wet_step`` kPa while the void ratio is above the goal (wetting collapse only densifies).

:class:`PathPolicy` is the family of paths a black-box optimiser searches (``dem_lab.envs.optimise``):
go to a waypoint net stress while lowering the suction to a waypoint suction, wet fully there,
then go to the goal. ``load_first``, ``wet_first`` and ``surcharge_first`` are three of its paths.
"""

from __future__ import annotations

import numpy as np

from .. import bounds

ORDERS = ("load_first", "wet_first", "surcharge_first")
#: default surcharge of ``surcharge_first``: the factor on the goal net stresses
SURCHARGE = 2.0


class ScriptedPolicy:
    """Deterministic path towards the task's goal; ``policy(obs) -> action`` (float32, in [-1, 1])."""

    def __init__(self, env, order: str = "load_first", wet_step: float = 10.0, surcharge: float = SURCHARGE):
        if order not in ORDERS:
            raise ValueError(f"order = {order!r}: must be one of {ORDERS}")
        surcharge = bounds.ENV_SURCHARGE.check("surcharge", surcharge)
        u = env.unwrapped
        self.config, self.task = u.config, u.task
        self.order, self.wet_step, self.surcharge = order, float(wet_step), float(surcharge)
        self.idx = {name: k for k, name in enumerate(u.observation_names)}

    def _get(self, obs, name):
        return float(obs[self.idx[name]])

    def _stress_action(self, obs, g1=None, g3=None):
        """Full-size stress increments from the commanded stresses towards ``(g1, g3)`` kPa (default the goal)."""
        cfg = self.config
        t1, t3 = self._get(obs, "sigma1_target"), self._get(obs, "sigma3_target")
        g1 = self.task.goal_sigma1 if g1 is None else g1
        g3 = self.task.goal_sigma3 if g3 is None else g3
        if cfg.action_mode == "pq":
            d = (0.5 * ((g1 + g3) - (t1 + t3)), (g1 - g3) - (t1 - t3))
        else:
            d = (g1 - t1, g3 - t3)
        return np.clip(np.array(d) / cfg.max_dsigma, -1.0, 1.0)

    def _at_goal(self, obs):
        return self.task.at_goal_stress(_Stress(self._get(obs, "sigma1_target"), self._get(obs, "sigma3_target")))

    def __call__(self, obs) -> np.ndarray:
        cfg, s = self.config, self._get(obs, "suction")
        load = self._stress_action(obs)
        wet_full = -min(s / cfg.max_dsuction, 1.0)
        if self.task.name == "target_void_ratio":
            if not self._at_goal(obs):
                a = (*load, 0.0)
            elif self._get(obs, "e") > self.task.goal_e and s > 0.0:
                a = (*load, -min(self.wet_step, s) / cfg.max_dsuction)
            else:
                a = (*load, 0.0)
        elif self.order == "wet_first" and s > 0.0:
            a = (0.0, 0.0, wet_full)
        elif self.order == "surcharge_first" and s > 0.0:
            g1, g3 = self.surcharge * self.task.goal_sigma1, self.surcharge * self.task.goal_sigma3
            a = (*self._stress_action(obs, g1, g3), wet_full if _near(self, obs, g1, g3) else 0.0)
        elif not self._at_goal(obs):
            a = (*load, 0.0)
        else:
            a = (*load, wet_full)
        return np.asarray(a, dtype=np.float32)


class _Stress:
    """The two attributes ``Task.at_goal_stress`` reads."""

    def __init__(self, sigma1, sigma3):
        self.sigma1, self.sigma3 = sigma1, sigma3


def _near(policy, obs, g1, g3) -> bool:
    """The commanded stresses within the task's ``goal_tol`` of ``(g1, g3)`` kPa."""
    t1, t3 = policy._get(obs, "sigma1_target"), policy._get(obs, "sigma3_target")
    tol = policy.task.goal_tol
    return abs(t1 - g1) <= tol * g1 and abs(t3 - g3) <= tol * g3


class PathPolicy(ScriptedPolicy):
    """A three-leg path of task ``min_collapse`` (module docstring): to the waypoint net stresses
    ``(sigma1, sigma3)`` kPa while lowering the suction to ``suction`` kPa, wet fully there, then
    to the goal; full-size increments, from the observation alone."""

    def __init__(self, env, sigma1: float, sigma3: float, suction: float):
        super().__init__(env, "load_first")
        if self.task.name == "target_void_ratio":
            raise ValueError("PathPolicy: task target_void_ratio has its own scripted path (ScriptedPolicy)")
        self.waypoint = (float(sigma1), float(sigma3), float(suction))

    def __call__(self, obs) -> np.ndarray:
        cfg, s = self.config, self._get(obs, "suction")
        w1, w3, ws = self.waypoint
        if s <= 0.0:  # wetted: to the goal
            return np.asarray((*self._stress_action(obs), 0.0), dtype=np.float32)
        if _near(self, obs, w1, w3) and s <= ws + cfg.suction_zero_tol:  # at the waypoint: wet fully
            return np.asarray((*self._stress_action(obs, w1, w3), -min(s / cfg.max_dsuction, 1.0)), dtype=np.float32)
        ds = np.clip((ws - s) / cfg.max_dsuction, -1.0, 0.0)  # towards the waypoint, never re-drying
        return np.asarray((*self._stress_action(obs, w1, w3), ds), dtype=np.float32)
