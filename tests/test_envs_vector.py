"""The natively vectorized ``dem_lab/WettingPath-v0``: NEXT_STEP autoreset, equality with single envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from dem_lab.envs.vector import WettingPathVectorEnv
from gymnasium.vector import AutoresetMode

from dem_lab.cell import StageError

ENV_ID = "dem_lab/WettingPath-v0"
TINY = {"n": 80, "specimen_seeds": (0, 1), "max_dem_steps": 20_000}


def actions_for(rng, num_envs):
    """Random increments biased towards loading (most steps run the DEM, some hit the interlock)."""
    return (rng.uniform(-1, 1, (num_envs, 3)) * [0.6, 0.6, 1.0] + [0.3, 0.3, 0.0]).astype(np.float32)


def test_make_vec_uses_the_native_vector_env():
    envs = gym.make_vec(ENV_ID, num_envs=8, **TINY)
    assert isinstance(envs, WettingPathVectorEnv)
    assert envs.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert envs.observation_space.shape == (8, 33) and envs.action_space.shape == (8, 3)
    assert envs.max_episode_steps == gym.spec(ENV_ID).max_episode_steps == 40
    obs, info = envs.reset(seed=0)
    assert obs.shape == (8, 33) and obs.dtype == np.float32 and info["_specimen_seed"].all()


def test_vector_env_equals_single_envs_stepped_one_by_one_with_next_step_autoreset():
    """Sub-env k of ``reset(seed=s)`` follows ``WettingPathEnv`` reset with ``seed=s + k``; after a
    sub-env ends, the next vector step resets it: reset observation, reward 0, both flags False."""
    num, seed, n_steps = 3, 7, 10
    kw = {**TINY, "max_episode_steps": 3}
    envs = gym.make_vec(ENV_ID, num_envs=num, **kw)
    singles = [gym.make(ENV_ID, **kw) for _ in range(num)]
    obs_v, _ = envs.reset(seed=seed)
    for k, env in enumerate(singles):
        np.testing.assert_array_equal(obs_v[k], env.reset(seed=seed + k)[0])
    rng = np.random.default_rng(0)
    done = np.zeros(num, dtype=bool)
    autoresets = 0
    for _ in range(n_steps):
        actions = actions_for(rng, num)
        obs_v, r_v, te_v, tr_v, _ = envs.step(actions)
        for k, env in enumerate(singles):
            if done[k]:
                obs, r, te, tr = env.reset()[0], 0.0, False, False
                autoresets += 1
            else:
                obs, r, te, tr, _ = env.step(actions[k])
            np.testing.assert_array_equal(obs_v[k], obs)
            assert (r_v[k], te_v[k], tr_v[k]) == (r, te, tr)
            done[k] = te or tr
    assert autoresets >= num  # every sub-env went through at least one autoreset


def test_vector_env_reports_errors_per_sub_env_without_raising(monkeypatch):
    """A stage error in one sub-env ends that episode (terminated, info["error"]); the others go on."""
    envs = gym.make_vec(ENV_ID, num_envs=3, **TINY)
    envs.reset(seed=0)
    cell = envs.cells[1]

    def failing_stage(name, **kw):
        raise StageError(f"stage {name} could not hold the state (test)")
        yield

    monkeypatch.setattr(cell, "stage_steps", failing_stage)
    _, reward, terminated, truncated, info = envs.step(np.tile(np.float32([0.2, 0.2, 0.0]), (3, 1)))
    assert terminated.tolist() == [False, True, False] and not truncated.any()
    assert info["_error"].tolist() == [False, True, False]
    assert info["error"][1] == "StageError: stage load could not hold the state (test)"
    assert reward[1] < -0.5 and info["dem_steps"][0] > 0


def test_reset_mask_resets_only_the_chosen_sub_envs():
    envs = gym.make_vec(ENV_ID, num_envs=2, **TINY)
    envs.reset(seed=0)
    envs.step(np.full((2, 3), 0.3, dtype=np.float32))
    before = envs.cells[1].sim.step_count
    obs, info = envs.reset(options={"reset_mask": np.array([True, False])})
    assert envs.cells[1].sim.step_count == before and info["_specimen_seed"].tolist() == [True, False]
    with pytest.raises(ValueError, match="reset_mask"):
        envs.reset(options={"reset_mask": [True, False]})


def test_async_vector_env_runs_the_env_in_worker_processes():
    envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="async", **TINY)
    try:
        obs, _ = envs.reset(seed=0)
        obs2, reward, terminated, truncated, _ = envs.step(np.full((2, 3), 0.2, dtype=np.float32))
        assert obs2.shape == (2, 33) and np.isfinite(obs2).all() and not terminated.any()
    finally:
        envs.close()


def test_vector_render_returns_one_frame_per_specimen():
    envs = gym.make_vec(ENV_ID, num_envs=2, render_mode="rgb_array", render_px=(64, 96), **TINY)
    envs.reset(seed=0)
    frames = envs.render()
    assert len(frames) == 2 and all(f.shape == (96, 64, 3) and f.dtype == np.uint8 for f in frames)
