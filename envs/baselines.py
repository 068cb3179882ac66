"""Scripted baselines for ``dem_lab/WettingPath-v0``: what a lab technician would do.

``ScriptedPolicy(env, order)`` acts from the observation alone (commanded stresses, suction,
void ratio and goal are all observed), in full-size increments:

* ``min_collapse``: ``order="load_first"`` (the classical collapse test, seed section 3.2: load
  to the goal net stress, then wet at constant stress) or ``order="wet_first"`` (wet the
  specimen at its initial low stress, then load);
* ``target_void_ratio``: load to the goal stress, then lower the suction in steps of
  ``wet_step`` kPa while the void ratio is above the goal (wetting collapse only densifies).
"""

from __future__ import annotations

import numpy as np

ORDERS = ("load_first", "wet_first")


class ScriptedPolicy:
    """Deterministic path towards the task's goal; ``policy(obs) -> action`` (float32, in [-1, 1])."""

    def __init__(self, env, order: str = "load_first", wet_step: float = 10.0):
        if order not in ORDERS:
            raise ValueError(f"order = {order!r}: must be one of {ORDERS}")
        u = env.unwrapped
        self.config, self.task = u.config, u.task
        self.order, self.wet_step = order, float(wet_step)
        self.idx = {name: k for k, name in enumerate(u.observation_names)}

    def _get(self, obs, name):
        return float(obs[self.idx[name]])

    def _stress_action(self, obs):
        cfg = self.config
        t1, t3 = self._get(obs, "sigma1_target"), self._get(obs, "sigma3_target")
        g1, g3 = self.task.goal_sigma1, self.task.goal_sigma3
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
        elif not self._at_goal(obs):
            a = (*load, 0.0)
        else:
            a = (*load, wet_full)
        return np.asarray(a, dtype=np.float32)


class _Stress:
    """The two attributes ``Task.at_goal_stress`` reads."""

    def __init__(self, sigma1, sigma3):
        self.sigma1, self.sigma3 = sigma1, sigma3
