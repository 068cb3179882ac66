"""Natively vectorized ``dem_lab/WettingPath-v0``: many specimens stepped together.

Every env step of every specimen is a generator of DEM step requests; one
:func:`~dem_lab.cell.batch.drive_batch` call runs them all in lockstep, so the batched kernel
behind ``drive_batch`` can step all specimens at once on several threads: it does when a
request is large enough to pay for waking a thread (``core.batch.thread_count``; the default
100-disc specimens are not, larger ones are). Autoreset is NEXT_STEP (as
Gymnasium's ``CartPoleVectorEnv``): the step after a sub-env terminates or truncates resets it,
returns its first observation with reward 0 and ``terminated = truncated = False``, and ignores
its action.

Seeding matches single envs: ``reset(seed=s)`` seeds sub-env ``k`` with ``s + k``, so sub-env
``k`` follows exactly the episodes of ``WettingPathEnv`` reset with ``seed=s + k`` and stepped
with the same actions (``gym.make`` and ``gym.make_vec`` both apply the registered
``max_episode_steps``, 40). Autoresets reuse the ``options`` of the last ``reset`` call.
"""

from __future__ import annotations

import numbers

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..cell.batch import drive_batch
from . import spaces
from .config import EnvConfig, reset_options
from .episode import SpecimenEpisode
from .tasks import make_task


class WettingPathVectorEnv(VectorEnv):
    """``num_envs`` specimens of ``WettingPathEnv`` (same keywords; see its docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, max_episode_steps: int | None = 40,
                 **kwargs):
        if isinstance(num_envs, bool) or not isinstance(num_envs, numbers.Integral) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r}: must be an integer >= 1")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode = {render_mode!r}: must be None or one of {self.metadata['render_modes']}")
        if max_episode_steps is not None and (isinstance(max_episode_steps, bool) or not isinstance(
                max_episode_steps, numbers.Integral) or max_episode_steps < 1):
            raise ValueError(f"max_episode_steps = {max_episode_steps!r}: must be an integer >= 1 or None")
        self.num_envs = int(num_envs)
        self.max_episode_steps = max_episode_steps
        self.render_mode = render_mode
        self.config = EnvConfig.from_keywords(kwargs)
        self.task = make_task(self.config)
        self._episodes = [SpecimenEpisode(self.config, self.task) for _ in range(self.num_envs)]
        self.single_observation_space = self._episodes[0].observation_space
        self.single_action_space = spaces.action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_names = tuple(f[0] for f in spaces.observation_fields(self._episodes[0].n_bins))
        self._rngs = [None] * self.num_envs
        self._autoreset = np.zeros(self.num_envs, dtype=np.bool_)
        self._options = None

    @property
    def cells(self) -> list:
        """The sub-envs' :class:`~dem_lab.cell.TriaxialCell` objects."""
        return [ep.cell for ep in self._episodes]

    def reset(self, *, seed=None, options: dict | None = None):
        # the base class seeds the vector env's own generator, from an int only (not a seed per sub-env)
        super().reset(seed=seed if seed is None or isinstance(seed, numbers.Integral) else None)
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, numbers.Integral):
            seeds = [int(seed) + k for k in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed = {seed!r}: need an int or one seed per sub-env ({self.num_envs})")
        try:
            options = reset_options(options)
        except ValueError as exc:
            for ep in self._episodes:
                ep.refuse(exc)
            raise
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=np.bool_)
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (self.num_envs,)):
            raise ValueError(f"options['reset_mask'] = {mask!r}: must be a bool array of shape ({self.num_envs},)")
        self._options = options
        obs = np.zeros(self.observation_space.shape, dtype=np.float32)
        infos = {}
        for k, ep in enumerate(self._episodes):
            if not mask[k]:
                if ep.cell is not None:
                    obs[k] = ep.observe()[0]
                continue
            if seeds[k] is not None or self._rngs[k] is None:
                self._rngs[k], _ = seeding.np_random(seeds[k])
            obs[k], info = ep.reset(self._rngs[k], options)
            infos = self._add_info(infos, info, k)
            self._autoreset[k] = False
        return obs, infos

    def step(self, actions):
        actions = spaces.check_action_type(actions)
        if actions.shape != self.action_space.shape:
            raise ValueError(f"actions shape {actions.shape}: must be {self.action_space.shape}")
        for ep in self._episodes:
            ep.check_started()
        n = self.num_envs
        obs = np.zeros(self.observation_space.shape, dtype=np.float32)
        rewards = np.zeros(n, dtype=np.float64)
        terminated = np.zeros(n, dtype=np.bool_)
        truncated = np.zeros(n, dtype=np.bool_)
        infos = {}
        active, stages = [], []
        for k, ep in enumerate(self._episodes):
            if self._autoreset[k]:
                obs[k], info = ep.reset(self._rngs[k], self._options)
                infos = self._add_info(infos, info, k)
            else:
                active.append(k)
                stages.append(ep.begin(actions[k]))
        outcomes = drive_batch([self._episodes[k].cell for k in active], stages)
        for k, outcome in zip(active, outcomes, strict=True):
            ep = self._episodes[k]
            obs[k], rewards[k], terminated[k], _, info = ep.end(outcome)
            # as gymnasium's TimeLimit: truncated once the budget is used, whether or not terminated
            truncated[k] = self.max_episode_steps is not None and ep.steps >= self.max_episode_steps
            infos = self._add_info(infos, info, k)
        self._autoreset = terminated | truncated
        return obs, rewards, terminated, truncated, infos

    def render(self):
        if self.render_mode is None:
            return None
        return tuple(ep.render() for ep in self._episodes)
