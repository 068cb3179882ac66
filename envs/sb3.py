"""Stable-Baselines3 ``VecEnv`` over the natively batched ``WettingPathVectorEnv``.

SB3 steps its ``VecEnv`` with ``step_async`` / ``step_wait``; wrapping single envs in its
``DummyVecEnv`` steps them one after the other. :class:`SB3VecEnv` hands the actions of all
specimens to one :meth:`WettingPathVectorEnv.step`, so their DEM steps run in lockstep through one
batched kernel call (``dem_lab.cell.batch.drive_batch``), and translates the two autoreset
conventions: the native env resets a finished sub-env on the *next* step (Gymnasium NEXT_STEP),
SB3 expects the first observation of the new episode in the *same* step. So when sub-env ``k``
ends, the adapter resets it at once (``options["reset_mask"]``), returns the new episode's first
observation, and puts in ``infos[k]``:

* ``terminal_observation``: the last observation of the finished episode (SB3's convention);
* ``TimeLimit.truncated``: True when the episode was cut by the step budget, not terminated;
* ``episode``: ``{"r": return, "l": length, "t": seconds since the adapter was made}``, the dict
  of Gymnasium's ``RecordEpisodeStatistics`` and SB3's ``Monitor``, which SB3's logger reads
  (``rollout/ep_rew_mean``) without a ``VecMonitor``.

Seeding matches ``DummyVecEnv`` over ``gym.make`` envs (``make_vec_env(..., seed=s)``): sub-env
``k`` is seeded ``s + k`` and autoresets continue its random stream, so with the same actions both
give the same observations, rewards and episode ends (tests/test_envs_sb3.py). Needs the ``rl``
extra (``pip install 'dem-lab[rl]'``).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv

from . import spaces
from .vector import WettingPathVectorEnv


class SB3VecEnv(VecEnv):
    """SB3 ``VecEnv`` over a native vector env (module docstring).

    ``SB3VecEnv(WettingPathVectorEnv(num_envs=8, task="min_collapse"))``, or from the registry
    ``SB3VecEnv(gym.make_vec("dem_lab/WettingPath-v0", num_envs=8))``. ``PPO("MlpPolicy",
    SB3VecEnv(...))`` then collects 8 specimens' steps per kernel call.
    """

    def __init__(self, venv: WettingPathVectorEnv):
        mode = venv.metadata.get("autoreset_mode")
        if mode != AutoresetMode.NEXT_STEP:
            raise ValueError(f"autoreset_mode = {mode!r}: SB3VecEnv adapts a NEXT_STEP vector env")
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions = None
        self._return = np.zeros(self.num_envs)
        self._length = np.zeros(self.num_envs, dtype=np.int64)
        self._t0 = time.perf_counter()
        self._reset_kwargs: dict = {}

    # -- the VecEnv protocol ---------------------------------------------------------------------
    def reset(self):
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        self._reset_kwargs = dict(self._options[0]) if self._options[0] else {}
        obs, infos = self.venv.reset(seed=seeds, options=self._reset_kwargs or None)
        self.reset_infos = split_infos(infos, self.num_envs)
        self._return[:] = 0.0
        self._length[:] = 0
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        # refused as the env refuses them (envs/spaces.py), before a cast would turn True into 1
        self._actions = spaces.check_action_type(actions).astype(np.float32).reshape(self.venv.action_space.shape)

    def step_wait(self):
        obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
        dones = terminated | truncated
        per = split_infos(infos, self.num_envs)
        self._return += rewards
        self._length += 1
        for k in np.flatnonzero(dones):
            per[k]["terminal_observation"] = obs[k].copy()
            per[k]["TimeLimit.truncated"] = bool(truncated[k] and not terminated[k])
            per[k]["episode"] = {"r": float(self._return[k]), "l": int(self._length[k]),
                                 "t": round(time.perf_counter() - self._t0, 6)}
        if dones.any():
            new, reset_infos = self.venv.reset(options={**self._reset_kwargs, "reset_mask": dones})
            obs[dones] = new[dones]
            for k, info in enumerate(split_infos(reset_infos, self.num_envs)):
                if dones[k]:
                    self.reset_infos[k] = info
            self._return[dones] = 0.0
            self._length[dones] = 0
        return obs, rewards.astype(np.float32), dones, per

    def close(self) -> None:
        self.venv.close()

    def get_images(self):
        frames = self.venv.render()
        return list(frames) if frames is not None else [None] * self.num_envs

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """An attribute of the vector env (its sub-envs share their configuration), once per index."""
        return [getattr(self.venv, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        if len(self._get_indices(indices)) != self.num_envs:
            raise ValueError(f"set_attr({attr_name!r}): the sub-envs share one configuration; set it for all")
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        raise NotImplementedError(f"env_method({method_name!r}): the sub-envs of a native vector env are not "
                                  "Gymnasium envs; call the method on SB3VecEnv.venv")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._get_indices(indices))


def split_infos(infos: dict, n: int) -> list[dict]:
    """Gymnasium's vector info dict (``key`` with a ``_key`` mask) -> one dict per sub-env (SB3)."""
    out = [{} for _ in range(n)]
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        mask = infos.get("_" + key, np.ones(n, dtype=bool))
        for k in np.flatnonzero(mask):
            v = value[k]
            out[k][key] = v.item() if isinstance(v, np.generic) else v
    return out
