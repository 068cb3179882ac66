"""The Gymnasium env ``dem_lab/WettingPath-v0`` on tiny specimens (80 discs, small step caps)."""

from __future__ import annotations

import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from dem_lab.envs import episode as episode_mod
from dem_lab.envs.baselines import ScriptedPolicy
from dem_lab.envs.config import EnvConfig
from dem_lab.envs.wetting_path import WettingPathEnv
from gymnasium.utils.env_checker import check_env

import dem_lab
from dem_lab.core import SimulationError, servo_loop

ENV_ID = "dem_lab/WettingPath-v0"
TINY = {"n": 80, "specimen_seeds": (0, 1), "max_dem_steps": 20_000, "max_episode_steps": 20}


def make(**kw):
    return gym.make(ENV_ID, **{**TINY, **kw})


def random_action(rng):
    """Random increments biased towards loading (so that most steps run the DEM)."""
    return (rng.uniform(-1, 1, 3) * [0.5, 0.5, 1.0] + [0.3, 0.3, 0.0]).astype(np.float32)


def rollout(env, seed, n_steps=20, action_seed=123):
    """``n_steps`` seeded random actions with resets; returns everything the env gave back."""
    rng = np.random.default_rng(action_seed)
    out = [env.reset(seed=seed)[0]]
    for _ in range(n_steps):
        obs, r, te, tr, info = env.step(random_action(rng))
        out += [obs, r, te, tr, info.get("dem_steps", 0)]
        if te or tr:
            out.append(env.reset()[0])
    return out


def assert_same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


# -- registration -------------------------------------------------------------------------------
def test_registered_on_import_dem_lab():
    assert dem_lab.envs.WETTING_PATH_ID in gym.registry
    spec = gym.spec(ENV_ID)
    assert spec.entry_point == "dem_lab.envs.wetting_path:WettingPathEnv"
    assert spec.vector_entry_point == "dem_lab.envs.vector:WettingPathVectorEnv"
    env = make()
    assert isinstance(env.unwrapped, WettingPathEnv)


def test_registered_in_a_fresh_process_and_import_stays_light():
    """``gym.make("dem_lab:dem_lab/WettingPath-v0")`` imports dem_lab itself; ``import dem_lab``
    alone loads neither the env modules nor matplotlib."""
    code = (
        "import sys, gymnasium as gym\n"
        "import dem_lab\n"
        "assert 'dem_lab.envs.wetting_path' not in sys.modules and 'matplotlib' not in sys.modules\n"
        "env = gym.make('dem_lab:dem_lab/WettingPath-v0', n=80, specimen_seeds=(0,))\n"
        "obs, _ = env.reset(seed=0)\n"
        "print(type(env.unwrapped).__name__, obs.shape)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == "WettingPathEnv"
    code2 = "import gymnasium as gym\nenv = gym.make('dem_lab:dem_lab/WettingPath-v0')\nprint(env.spec.id)\n"
    out2 = subprocess.run([sys.executable, "-c", code2], capture_output=True, text=True, timeout=120)
    assert out2.returncode == 0, out2.stderr
    assert out2.stdout.strip() == ENV_ID


# -- API checkers ---------------------------------------------------------------------------------
def test_gymnasium_check_env_passes_without_warnings():
    env = make(render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("action_mode", ["sigma", "pq"])
def test_stable_baselines3_check_env_passes(action_mode):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = make(action_mode=action_mode, task="target_void_ratio").unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_checker.check_env(env, warn=True)
    assert [str(w.message) for w in caught] == []


# -- actions and observations -------------------------------------------------------------------------
def test_out_of_space_actions_are_clipped_and_reported_never_wrapped():
    a = make(max_dsigma=5.0)
    b = make(max_dsigma=5.0)
    a.reset(seed=0)
    b.reset(seed=0)
    _, _, _, _, info_a = a.step(np.array([7.0, -3.0, np.nan], dtype=np.float32))
    _, _, _, _, info_b = b.step(np.array([1.0, -1.0, 0.0], dtype=np.float32))
    assert info_a["action_clipped"] is True and info_b["action_clipped"] is False
    assert info_a["sigma1_target"] == info_b["sigma1_target"] == 25.0  # 20 kPa + 1 x 5 kPa, not wrapped
    assert info_a["sigma3_target"] == info_b["sigma3_target"] == 15.0
    assert info_a["suction"] == 147.0
    np.testing.assert_array_equal(a.unwrapped.cell.sim.pos, b.unwrapped.cell.sim.pos)


def test_pq_actions_move_mean_and_deviator_stress():
    env = make(action_mode="pq", max_dsigma=20.0)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.5, 0.5, -1.0], dtype=np.float32))
    assert info["sigma1_target"] == pytest.approx(20.0 + 10.0 + 5.0)
    assert info["sigma3_target"] == pytest.approx(20.0 + 10.0 - 5.0)
    assert info["suction"] == pytest.approx(147.0 - 30.0)


def test_observations_are_finite_float32_and_in_bounds():
    env = make()
    for i, x in enumerate(rollout(env, seed=3, n_steps=12)):
        if isinstance(x, np.ndarray):
            assert x.dtype == np.float32 and np.isfinite(x).all(), i
            assert env.observation_space.contains(x), i
    names = env.unwrapped.observation_names
    assert len(names) == env.observation_space.shape[0] == 33
    assert names[:10] == ("eps1", "eps3", "epsv", "e", "sigma1", "sigma3", "sigma1_target", "sigma3_target",
                          "suction", "P_s")


def test_nan_in_a_record_is_replaced_and_reported(monkeypatch):
    env = make()
    env.reset(seed=0)
    real = episode_mod.last_record

    def poisoned(cell):
        rec = dict(real(cell))
        rec["e"] = float("nan")
        rec["sigma1"] = float("inf")
        return rec

    monkeypatch.setattr(episode_mod, "last_record", poisoned)
    obs, reward, _, _, info = env.step(np.zeros(3, dtype=np.float32))
    assert np.isfinite(obs).all() and np.isfinite(reward)
    assert info["nan_replaced"] is True and info["nan_fields"] == "e,sigma1"


# -- episode ends ------------------------------------------------------------------------------------
def test_stage_error_ends_the_episode_with_info_error():
    """A step cap the servo cannot meet makes the cell raise StageError: terminated, not raised."""
    env = make(max_dem_steps=40)
    env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(np.array([1.0, 1.0, 0.0], dtype=np.float32))
    assert terminated is True and truncated is False
    assert info["error"].startswith("StageError") and "did not reach its target" in info["error"]
    assert info["failure"] == "cell error" and reward < -0.5
    assert np.isfinite(obs).all()


def test_dem_blow_up_ends_the_episode_with_info_error(monkeypatch):
    env = make()
    env.reset(seed=0)
    sim = env.unwrapped.cell.sim

    def blow_up(n_steps):
        raise SimulationError("non-finite state of disc 3 (test)", sim.step_count, 3)

    monkeypatch.setattr(sim, "run", blow_up)
    monkeypatch.setattr(servo_loop.ServoLoop, "run", lambda loop: blow_up(0))  # the compiled loop's steps
    _, _, terminated, _, info = env.step(np.array([0.2, 0.2, 0.0], dtype=np.float32))
    assert terminated is True and "non-finite state of disc 3" in info["error"]


def test_commanded_failure_ratio_is_refused_by_the_interlock():
    env = make(failure_ratio=2.0, max_dsigma=25.0, goal_sigma1=100.0, goal_sigma3=100.0)
    env.reset(seed=0)
    steps_before = env.unwrapped.cell.sim.step_count
    _, reward, terminated, _, info = env.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))  # 45 / 20 kPa
    assert terminated is True and info["failure"] == "stress ratio (commanded)"
    assert env.unwrapped.cell.sim.step_count == steps_before and reward < -0.5


@pytest.mark.parametrize("task, penalty", [("min_collapse", 1.0), ("avoid_failure", 5.0)])
def test_failure_costs_the_task_penalty(task, penalty):
    """A refused command (interlock) changes no state, so its reward is exactly
    ``-STEP_COST - failure_penalty``: 1 for the other tasks, 5 for ``avoid_failure``."""
    env = make(task=task, failure_ratio=2.0, max_dsigma=25.0, goal_sigma1=150.0, goal_sigma3=100.0)
    env.reset(seed=0)
    _, reward, terminated, _, info = env.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))  # 45 / 20 kPa
    assert terminated is True and info["failure"] == "stress ratio (commanded)"
    assert reward == pytest.approx(-0.01 - penalty)


def test_avoid_failure_defaults_to_a_high_stress_ratio_and_has_no_void_ratio_goal():
    task = make(task="avoid_failure").unwrapped.task
    assert (task.goal_sigma1, task.goal_sigma3) == (270.0, 100.0)
    with pytest.raises(ValueError, match="goal_e = 0.25: the avoid_failure task has no void ratio goal"):
        make(task="avoid_failure", goal_e=0.25)


def test_truncation_at_the_step_budget():
    env = make(max_episode_steps=2)
    env.reset(seed=0)
    flags = [env.step(np.zeros(3, dtype=np.float32))[2:4] for _ in range(2)]
    assert flags == [(False, False), (False, True)]


@pytest.mark.parametrize("task", ["min_collapse", "target_void_ratio"])
def test_scripted_path_reaches_the_goal(task):
    # the tiny walled specimen (jammed by its walls) stays at e ~ 0.26 up to the goal stress, so a goal
    # just below it is reached by partial wetting; the periodic one is denser there already
    kw = {"goal_e": 0.2615, "e_tol": 0.003, "boundary": "walls"} if task == "target_void_ratio" else {}
    env = make(task=task, **kw)
    policy = ScriptedPolicy(env)
    obs, _ = env.reset(seed=0)
    total = 0.0
    for _ in range(20):
        obs, r, te, tr, info = env.step(policy(obs))
        total += r
        if te or tr:
            break
    assert te and info["is_success"] and "failure" not in info
    assert total > 1.0
    if task == "min_collapse":
        assert info["suction"] == 0.0 and info["collapse_strain"] >= 0.0


def _play(env, policy, seed=0, steps=20):
    """One episode; returns the (commanded sigma1, sigma3, suction) of each observation, the actions
    and the last info."""
    obs, _ = env.reset(seed=seed)
    seen, actions = [], []
    for _ in range(steps):
        seen.append(tuple(policy._get(obs, k) for k in ("sigma1_target", "sigma3_target", "suction")))
        actions.append(policy(obs))
        obs, _, te, tr, info = env.step(actions[-1])
        if te or tr:
            break
    seen.append(tuple(policy._get(obs, k) for k in ("sigma1_target", "sigma3_target", "suction")))
    return seen, actions, info


def test_surcharge_first_loads_beyond_the_goal_wets_there_then_unloads_to_it():
    env = make(max_dem_steps=150_000)  # the env's default cap: unloading the tiny specimen needs more than TINY's
    policy = ScriptedPolicy(env, "surcharge_first", surcharge=1.5)
    g1, g3 = policy.task.goal_sigma1, policy.task.goal_sigma3
    seen, _, info = _play(env, policy)
    assert info["is_success"] and info["suction"] == 0.0
    s0 = seen[0][2]
    top = max(range(len(seen)), key=lambda k: seen[k][0])
    assert seen[top][0] == pytest.approx(1.5 * g1, rel=0.05) and seen[top][1] == pytest.approx(1.5 * g3, rel=0.05)
    for (a1, a3, a_s), (b1, b3, b_s) in zip(seen, seen[1:], strict=False):
        if b_s < a_s:  # every wetting step is at the surcharge
            assert (a1, a3) == pytest.approx((1.5 * g1, 1.5 * g3), rel=0.05)
            assert (b1, b3) == pytest.approx((1.5 * g1, 1.5 * g3), rel=0.05)
    assert all(s == s0 for _, _, s in seen[:top])  # no wetting on the way up
    assert seen[-1][0] == pytest.approx(g1, rel=0.05) and seen[-1][1] == pytest.approx(g3, rel=0.05)


@pytest.mark.parametrize("order", ["load_first", "wet_first"])
def test_path_policy_through_the_scripted_waypoints_is_the_scripted_path(order):
    from dem_lab.envs.baselines import PathPolicy

    env = make(max_dem_steps=150_000)
    scripted = ScriptedPolicy(env, order)
    cfg, task = scripted.config, scripted.task
    w = (task.goal_sigma1, task.goal_sigma3, cfg.initial_suction) if order == "load_first" else (
        cfg.initial_sigma1, cfg.initial_sigma3, 0.0)
    _, ours, info_ours = _play(env, PathPolicy(env, *w))
    _, theirs, info_theirs = _play(env, scripted)
    assert len(ours) == len(theirs) and info_ours["is_success"] and info_theirs["is_success"]
    for a, b in zip(ours, theirs, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-6)


def test_optimiser_waypoints_span_the_box_inside_the_interlocks():
    from dem_lab.envs.optimise import waypoint

    cfg = EnvConfig()
    assert waypoint(cfg, [0, 0, 0]) == pytest.approx((cfg.stress_min, cfg.stress_min, 0.0))
    s1, s3, s = waypoint(cfg, [1, 1, 1])
    assert s1 == cfg.stress_max and s == cfg.initial_suction and s1 / s3 <= 0.9 * cfg.failure_ratio
    p1, p3, _ = waypoint(cfg, [0.5, 0.0, 0.2])
    assert p1 == p3 == pytest.approx(cfg.stress_min + 0.5 * (0.9 * cfg.stress_max - cfg.stress_min))


def test_cma_es_reports_the_best_path_it_tried_with_that_paths_return():
    pytest.importorskip("cma")
    from dem_lab.envs.baselines import PathPolicy
    from dem_lab.envs.evaluation import run_episodes
    from dem_lab.envs.optimise import optimise

    env = make(specimen_seeds=(0,))
    found = optimise(env, (0,), generations=1, popsize=2, seed=1)
    assert found["evaluations"] == len(found["history"]) == 2
    assert found["train_mean_return"] == max(h["mean_return"] for h in found["history"])
    again = run_episodes(env, lambda _: PathPolicy(env, *found["waypoint"]), (0,), 0)
    assert again[0]["return"] == pytest.approx(found["train_mean_return"])
    assert found["env_steps"] >= again[0]["steps"] > 0


# -- bad input -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw, match", [
    ({"task": "max_collapse"}, "task = 'max_collapse'"),
    ({"action_mode": "xy"}, "action_mode = 'xy'"),
    ({"n": 5}, "n = 5"),
    ({"goal_sigma1": 1e5}, "goal_sigma1 = 100000"),
    ({"goal_sigma1": 350.0, "goal_sigma3": 100.0}, "stress ratio 3.5"),
    ({"task": "target_void_ratio", "goal_e": 0.05}, "goal_e = 0.05"),
    ({"goal_e": 0.2}, "goal_e = 0.2"),
    ({"max_dsigma": -1.0}, "max_dsigma = -1.0"),
    ({"specimen_seeds": ()}, "specimen_seeds = ()"),
    ({"render_mode": "human"}, "render_mode = 'human'"),
])
def test_bad_construction_values_are_named(kw, match):
    with pytest.raises(ValueError, match=match.replace("(", r"\(").replace(")", r"\)")):
        WettingPathEnv(**{**{k: v for k, v in TINY.items() if k != "max_episode_steps"}, **kw})


@pytest.mark.parametrize("options, match", [
    ({"suction": -5.0}, "suction"),
    ({"sigma1": 1e6}, "sigma1"),
    ({"p": 50.0, "sigma1": 60.0}, "p = 50.0"),
    ({"sigma1": 100.0, "sigma3": 10.0}, "stress ratio 10"),
    ({"temperature": 20}, "temperature"),
    ({"specimen_seed": -1}, "specimen_seed = -1"),
])
def test_bad_reset_options_are_named(options, match):
    env = make()
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options=options)


def test_a_specimen_the_library_cannot_generate_is_named_at_the_first_reset(monkeypatch):
    paper = episode_mod.Specimen.paper

    def jams_for_seed_0(n, seed, **kw):   # as the relaxation does for some seeds below 80 discs
        if seed == 0:
            raise RuntimeError("specimen generation did not converge in 5 draws")
        return paper(n=n, seed=seed, **kw)
    monkeypatch.setattr(episode_mod.Specimen, "paper", jams_for_seed_0)
    env = make(n=80, specimen_seeds=(1, 0))
    with pytest.raises(ValueError, match="specimen seed 0 with n = 80"):
        env.reset(seed=0)
    with pytest.raises(ValueError, match=r"n = 60 discs: must be an integer in \[80, 5443\] discs"):
        make(n=60, boundary="walls")
    with pytest.raises(ValueError, match=r"n = 37 discs: must be an integer in \[38, 5443\] discs"):
        make(n=37)  # a periodic cell holds fewer discs (bounds.PERIODIC_DISCS_MIN)
    with pytest.raises(ValueError, match=r"boundary = 'round': must be one of \('periodic', 'walls'\)"):
        make(boundary="round")


def test_reset_options_set_the_initial_state():
    env = make()
    _, info = env.reset(seed=0, options={"sigma1": 40.0, "sigma3": 30.0, "suction": 60.0, "specimen_seed": 1})
    assert (info["sigma1_target"], info["sigma3_target"], info["suction"], info["specimen_seed"]) == (40, 30, 60, 1)
    ds = env.unwrapped.cell.results
    assert float(ds.suction[-1]) == 60.0 and abs(float(ds.sigma1[-1]) - 40.0) < 0.05 * 40.0


# -- pickling, determinism, rendering ------------------------------------------------------------------------
def test_pickled_env_continues_identically():
    env = make()
    rng = np.random.default_rng(5)
    env.reset(seed=2)
    for _ in range(3):
        assert not any(env.step(rng.uniform(0.1, 0.4, 3).astype(np.float32))[2:4])
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(3):
        a = rng.uniform(-0.2, 0.4, 3).astype(np.float32) * np.float32([1, 1, -1])
        assert_same(env.step(a)[:4], clone.step(a)[:4])


def test_same_seed_same_20_step_rollout():
    a, b = rollout(make(), seed=11), rollout(make(), seed=11)
    assert_same(a, b)
    assert sum(x for x in a if isinstance(x, int) and not isinstance(x, bool)) > 1000  # DEM steps ran


def test_rgb_array_render_draws_the_specimen():
    env = make(render_mode="rgb_array", render_px=(120, 200))
    env.reset(seed=0)
    env.step(np.array([0.5, 0.5, -0.5], dtype=np.float32))
    frame = env.render()
    assert frame.shape == (200, 120, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 10  # discs, chains, walls, background
    assert (frame < 250).any(axis=-1).mean() > 0.2


def test_every_default_specimen_collapses_on_the_load_first_path():
    """The default specimens (periodic cell, 100 discs, seeds 0-7) all collapse on wetting at the goal stress
    (docs/envs.md: 0.0096-0.0351 on load_first); between walls at 150 discs three of these seeds did not."""
    cfg = EnvConfig()
    assert cfg.boundary == "periodic" and cfg.specimen_seeds == tuple(range(8))
    strains = []
    for seed in cfg.specimen_seeds:
        env = gym.make(ENV_ID, specimen_seeds=(seed,))
        policy = ScriptedPolicy(env, "load_first")
        obs, _ = env.reset(seed=0)
        while True:
            obs, _, te, tr, info = env.step(policy(obs))
            if te or tr:
                break
        assert info["is_success"], (seed, info)
        strains.append(info["collapse_strain"])
    assert min(strains) > 0.001, strains
