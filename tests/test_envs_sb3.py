"""The Stable-Baselines3 adapter over the native vector env (envs/sb3.py); skipped without SB3."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from dem_lab.envs.sb3 import SB3VecEnv, split_infos  # noqa: E402
from dem_lab.envs.vector import WettingPathVectorEnv  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402

ENV_ID = "dem_lab/WettingPath-v0"
TINY = {"n": 80, "specimen_seeds": (0, 1), "max_dem_steps": 20_000}


def actions_for(rng, num_envs):
    """Random increments biased towards loading: most steps run the DEM, some hit the interlock."""
    return (rng.uniform(-1, 1, (num_envs, 3)) * [0.6, 0.6, 1.0] + [0.3, 0.3, 0.0]).astype(np.float32)


def test_same_steps_as_dummy_vec_env_with_same_step_autoreset():
    """With the same seed and actions, SB3VecEnv over the native env gives what DummyVecEnv over
    ``gym.make`` envs gives: observations (the new episode's first one after an end), rewards,
    dones, ``terminal_observation`` and ``TimeLimit.truncated``."""
    num, seed = 3, 5
    kw = {**TINY, "max_episode_steps": 3}
    native = SB3VecEnv(WettingPathVectorEnv(num_envs=num, **kw))
    dummy = make_vec_env(lambda: gym.make(ENV_ID, **kw), n_envs=num)
    native.seed(seed)
    dummy.seed(seed)
    np.testing.assert_array_equal(native.reset(), dummy.reset())
    rng = np.random.default_rng(1)
    ends = 0
    for _ in range(8):
        a = actions_for(rng, num)
        native.step_async(a)
        dummy.step_async(a)
        o1, r1, d1, i1 = native.step_wait()
        o2, r2, d2, i2 = dummy.step_wait()
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        for k in np.flatnonzero(d1):
            np.testing.assert_array_equal(i1[k]["terminal_observation"], i2[k]["terminal_observation"])
            assert i1[k]["TimeLimit.truncated"] == i2[k]["TimeLimit.truncated"]
            ends += 1
    assert ends >= num      # every sub-env ended at least once (max 3 steps per episode)


def test_episode_statistics_at_every_episode_end():
    """``info["episode"]`` as RecordEpisodeStatistics / Monitor: return and length of the episode."""
    num = 2
    env = SB3VecEnv(WettingPathVectorEnv(num_envs=num, **TINY, max_episode_steps=2))
    env.seed(0)
    env.reset()
    rng = np.random.default_rng(2)
    total, length, seen = np.zeros(num), np.zeros(num, int), 0
    for _ in range(6):
        env.step_async(actions_for(rng, num))
        _, r, d, infos = env.step_wait()
        total += r
        length += 1
        for k in range(num):
            if d[k]:
                ep = infos[k]["episode"]
                assert ep["r"] == pytest.approx(total[k], rel=1e-6) and ep["l"] == length[k] and ep["t"] >= 0
                total[k], length[k] = 0.0, 0
                seen += 1
            else:
                assert "episode" not in infos[k]
    assert seen >= num


def test_ppo_learns_through_the_adapter_and_logs_episodes():
    from stable_baselines3 import PPO

    env = SB3VecEnv(WettingPathVectorEnv(num_envs=2, **TINY, max_episode_steps=2))
    model = PPO("MlpPolicy", env, n_steps=4, batch_size=8, n_epochs=1, seed=0, verbose=0)
    model.learn(total_timesteps=8)
    assert model.num_timesteps == 8
    assert len(model.ep_info_buffer) >= 2 and {"r", "l", "t"} <= set(model.ep_info_buffer[0])


def test_split_infos_follows_the_masks():
    infos = {"a": np.array([1.0, 2.0, 3.0]), "_a": np.array([True, False, True]), "b": np.array(["x", "y", "z"]),
             "_b": np.array([False, True, False])}
    assert split_infos(infos, 3) == [{"a": 1.0}, {"b": "y"}, {"a": 3.0}]


def test_refuses_a_same_step_vector_env():
    venv = WettingPathVectorEnv(num_envs=1, **TINY)
    venv.metadata = {**venv.metadata, "autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}
    with pytest.raises(ValueError, match="NEXT_STEP"):
        SB3VecEnv(venv)


@pytest.mark.parametrize("bad", [np.ones((2, 3), dtype=bool), np.full((2, 3), 0.5 + 1j), np.full((2, 3), "0.5")],
                         ids=["bool", "complex", "str"])
def test_refuses_boolean_complex_and_string_actions(bad):
    """As the env refuses them (tests/test_env_input.py): the adapter's cast to float32 would turn True
    into 1, drop an imaginary part and parse "0.5"."""
    env = SB3VecEnv(WettingPathVectorEnv(num_envs=2, **TINY))
    with pytest.raises(ValueError, match=r"must be real numbers \(float or integer\), not dtype"):
        env.step_async(bad)
    env.step_async(np.zeros((2, 3), dtype=np.int64))   # integers are numbers
    assert env._actions.dtype == np.float32
