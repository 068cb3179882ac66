"""Gymnasium environments over the virtual cell; ``import dem_lab.envs`` registers their ids.

* ``dem_lab/WettingPath-v0`` - :class:`~dem_lab.envs.wetting_path.WettingPathEnv` (choose a
  loading and wetting path), natively vectorized by
  :class:`~dem_lab.envs.vector.WettingPathVectorEnv` (``gymnasium.make_vec``), which
  :class:`~dem_lab.envs.sb3.SB3VecEnv` hands to Stable-Baselines3 as one ``VecEnv``.

Registration uses string entry points only, so importing ``dem_lab.envs`` does not import the env
modules (or matplotlib).
"""

from gymnasium.envs.registration import register, registry

WETTING_PATH_ID = "dem_lab/WettingPath-v0"

if WETTING_PATH_ID not in registry:
    register(
        id=WETTING_PATH_ID,
        entry_point="dem_lab.envs.wetting_path:WettingPathEnv",
        vector_entry_point="dem_lab.envs.vector:WettingPathVectorEnv",
        max_episode_steps=40,
    )

_LAZY = {"WettingPathEnv": "wetting_path", "WettingPathVectorEnv": "vector", "EnvConfig": "config", "TASKS": "tasks",
         "SB3VecEnv": "sb3"}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["TASKS", "WETTING_PATH_ID", "EnvConfig", "SB3VecEnv", "WettingPathEnv", "WettingPathVectorEnv"]
