"""The env's input handling: actions of the wrong type, misspelt keywords, stepping after truncation."""

from __future__ import annotations

import warnings

import dem_lab.envs  # noqa: F401  registers the env
import gymnasium as gym
import numpy as np
import pytest
from dem_lab.envs.vector import WettingPathVectorEnv
from dem_lab.envs.wetting_path import WettingPathEnv

ENV_ID = "dem_lab/WettingPath-v0"
TINY = {"n": 80, "specimen_seeds": (0,), "max_dem_steps": 20_000}
LOAD = np.array([0.2, 0.2, 0.0], dtype=np.float32)


@pytest.mark.parametrize("make", [lambda: gym.make(ENV_ID, max_episode_steps=1, **TINY),
                                  lambda: gym.wrappers.TimeLimit(WettingPathEnv(**TINY), max_episode_steps=1)])
def test_stepping_after_truncation_warns_and_runs_no_dem(make):
    """After TimeLimit truncates, a further step used to keep simulating without a warning."""
    env = make()
    env.reset(seed=0)
    obs, _, terminated, truncated, _ = env.step(LOAD)
    assert truncated and not terminated
    steps = env.unwrapped.cell.sim.step_count
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obs2, reward, terminated, truncated, info = env.step(LOAD)
    messages = [str(w.message) for w in caught]
    assert any("step() called after the episode ended (terminated or truncated)" in m for m in messages), messages
    assert not any("share an object" in m for m in messages), messages
    assert env.unwrapped.cell.sim.step_count == steps and info == {"error": "episode has ended"}
    np.testing.assert_array_equal(obs2, obs)
    assert reward == 0.0 and truncated
    env.reset(seed=0)   # a new episode steps again
    env.step(LOAD)
    assert env.unwrapped.cell.sim.step_count > 0


@pytest.mark.parametrize("action", [
    np.array([0.1 + 0.5j, 0.0, 0.0]), [True, False, True], np.ones(3, dtype=bool), ["0.5", "0", "0"],
    np.array(["1", "1", "1"]), [0.1, None, 0.2], [0.1, "a", 0.2],
])
def test_non_real_actions_are_refused(action):
    """Complex, boolean and string actions used to be converted silently (True -> 1, '0.5' -> 0.5)."""
    env = WettingPathEnv(**TINY)
    env.reset(seed=0)
    steps = env.cell.sim.step_count
    with pytest.raises(ValueError, match=r"action .*: must be real numbers \(float or integer\), not dtype"):
        env.step(action)
    assert env.cell.sim.step_count == steps   # no DEM run happened
    env.step(np.array([1, 1, 0], dtype=np.int64))   # integers are numbers
    assert env.cell.sim.step_count > steps


def test_vector_env_refuses_boolean_actions():
    env = WettingPathVectorEnv(num_envs=2, **TINY)
    env.reset(seed=0)
    steps = [c.sim.step_count for c in env.cells]
    with pytest.raises(ValueError, match="not dtype bool"):
        env.step(np.ones((2, 3), dtype=bool))
    assert [c.sim.step_count for c in env.cells] == steps


@pytest.mark.parametrize("make", [
    lambda: WettingPathEnv(nn=80),
    lambda: gym.make(ENV_ID, max_dem_step=10),
    lambda: WettingPathVectorEnv(num_envs=1, specimen_seed=(0,)),
])
def test_misspelt_keyword_is_a_value_error(make):
    """The docstring promises ValueError for bad keywords; a misspelt one used to be a TypeError."""
    with pytest.raises(ValueError, match=r"unknown keyword \(did you mean '(n|max_dem_steps|specimen_seeds)'\?\)"):
        make()


@pytest.mark.parametrize("seeds", [range(3), np.arange(3), [0, 1, 2], (np.int64(0), 1, 2)])
def test_specimen_seeds_take_any_sequence_of_integers(seeds):
    """``range(3)`` and ``np.arange(3)`` used to be refused as not a sequence of integers."""
    env = WettingPathEnv(n=80, specimen_seeds=seeds)
    assert env.config.specimen_seeds == (0, 1, 2) and all(type(s) is int for s in env.config.specimen_seeds)


@pytest.mark.parametrize("seeds", ["012", 3, {0: 1}, [], np.zeros((2, 2), dtype=int)])
def test_specimen_seeds_that_are_not_a_sequence_of_integers_are_refused(seeds):
    with pytest.raises(ValueError, match="(?s)specimen_seeds = .*: must be a non-empty sequence of integers >= 0"):
        WettingPathEnv(n=80, specimen_seeds=seeds)


@pytest.mark.parametrize("seeds,bad", [([0, -1], r"\[1\] = -1"), ([0.0], r"\[0\] = 0\.0")])
def test_a_seed_that_is_not_an_integer_ge_0_is_refused_naming_its_place_and_the_seed_bound(seeds, bad):
    with pytest.raises(ValueError, match=r"specimen_seeds" + bad + r": must be an integer in \[0, 2\*\*63\)"):
        WettingPathEnv(n=80, specimen_seeds=seeds)


@pytest.mark.parametrize("make", [lambda: gym.make(ENV_ID, **TINY), lambda: WettingPathEnv(**TINY)])
@pytest.mark.parametrize("options", [[1, 2], "p", 5])
def test_reset_options_not_a_dict_are_refused_and_step_says_why(make, options):
    """``reset(options=[1, 2])`` used to be a bare TypeError, and every later step a TypeError."""
    env = make()
    for _ in range(2):
        with pytest.raises(ValueError, match=r"reset options = .*: must be a dict \(keys sigma1, .*\) or None"):
            env.reset(seed=0, options=options)
    for _ in range(2):
        with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\): the last reset\(\) was refused "
                                               r"\(ValueError: reset options = "):
            env.step(LOAD)


def test_a_refused_reset_ends_the_running_episode():
    env = WettingPathEnv(**TINY)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="reset option sigma1"):
        env.reset(seed=0, options={"p": -1.0})
    with pytest.raises(RuntimeError, match=r"the last reset\(\) was refused \((ValueError|BoundsError): reset option"):
        env.step(LOAD)
    env.reset(seed=0)   # a good reset starts an episode again
    env.step(LOAD)
    assert env.cell.sim.step_count > 0


def test_vector_env_refuses_reset_options_not_a_dict():
    venv = WettingPathVectorEnv(2, **TINY)
    with pytest.raises(ValueError, match=r"reset options = \[1, 2\]: must be a dict"):
        venv.reset(seed=0, options=[1, 2])
    with pytest.raises(RuntimeError, match=r"the last reset\(\) was refused"):
        venv.step(np.stack([LOAD, LOAD]))
