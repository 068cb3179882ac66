"""Train PPO on ``dem_lab/WettingPath-v0`` for a short budget and compare it with two baselines.

Needs the ``rl`` extra (Stable-Baselines3 and PyTorch)::

    pip install -e ".[rl]"
    python examples/train_ppo.py                                  # min_collapse, 20k env steps
    python examples/train_ppo.py --task target_void_ratio --timesteps 50000 --save ppo_tvr.zip

Prints, per policy (uniform random actions, the scripted lab paths of
``dem_lab.envs.baselines`` and the trained PPO policy, deterministic), the mean return, the
success rate, the mean collapse strain accumulated while wetting and how the episodes ended,
over the same evaluation seeds. Training steps the specimens together: ``SB3VecEnv``
(``dem_lab.envs.sb3``) gives SB3 a ``VecEnv`` over the natively batched
``WettingPathVectorEnv``, so one PPO step of ``--n-envs`` specimens is one batched kernel call, and
its ``info["episode"]`` feeds SB3's episode log (``--vec dummy`` uses SB3's ``DummyVecEnv`` over
single envs instead, for comparison; docs/benchmarks.md). Observations and rewards are normalised
for PPO with ``VecNormalize`` (the raw observation mixes kPa and strains). At the default fidelity
one env step takes 10-40 ms on one core, so 20k steps are some minutes of training; this is a
smoke run of the pipeline, not a converged policy.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
from dem_lab.envs.baselines import ScriptedPolicy  # importing dem_lab registers the env

ENV_ID = "dem_lab/WettingPath-v0"


def evaluate(make_env, policy_for, episodes: int, seed: int) -> dict:
    """Run ``episodes`` episodes with seeds ``seed, seed + 1, ...``; ``policy_for(env)`` -> obs -> action."""
    env = make_env()
    act = policy_for(env)
    returns, successes, collapse, ends = [], 0, [], {}
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        total, done = 0.0, False
        while not done:
            obs, r, te, tr, info = env.step(act(obs))
            total += r
            done = te or tr
        returns.append(total)
        successes += bool(info["is_success"])
        collapse.append(info["collapse_strain"])
        end = "error" if "error" in info else info.get("failure") or ("success" if info["is_success"] else "truncated")
        ends[end] = ends.get(end, 0) + 1
    return {"return": float(np.mean(returns)), "return_std": float(np.std(returns)),
            "success": successes / episodes, "collapse_strain": float(np.mean(collapse)), "ends": ends}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="min_collapse", choices=("min_collapse", "target_void_ratio"))
    ap.add_argument("--timesteps", type=int, default=20_000, help="PPO training budget in env steps")
    ap.add_argument("--n-envs", type=int, default=8, help="specimens trained on together")
    ap.add_argument("--vec", default="native", choices=("native", "dummy"),
                    help="native: SB3VecEnv over the batched vector env; dummy: SB3 DummyVecEnv of single envs")
    ap.add_argument("--n", type=int, default=None, help="discs per specimen (default: the env's, 150)")
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--save", default=None, help="write the trained model (and VecNormalize stats) here")
    args = ap.parse_args(argv)

    from dem_lab.envs.sb3 import SB3VecEnv
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    kw = {"task": args.task, **({"n": args.n} if args.n else {})}

    def make_env():
        return gym.make(ENV_ID, **kw)

    if args.vec == "native":
        train = SB3VecEnv(gym.make_vec(ENV_ID, num_envs=args.n_envs, **kw))
        train.seed(args.seed)
    else:
        train = make_vec_env(make_env, n_envs=args.n_envs, seed=args.seed)
    venv = VecNormalize(train, gamma=0.99)
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=256, learning_rate=3e-4, gamma=0.99, seed=args.seed,
                verbose=0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.timesteps)
    train_s = time.perf_counter() - t0
    venv.training = False
    if args.save:
        model.save(args.save)
        venv.save(args.save + ".vecnormalize.pkl")

    def ppo_policy(env):
        return lambda obs: model.predict(venv.normalize_obs(obs[None]), deterministic=True)[0][0]

    def random_policy(env):
        rng = np.random.default_rng(args.seed)
        return lambda obs: rng.uniform(-1, 1, 3).astype(np.float32)

    policies = {"random": random_policy, "scripted load_first": lambda env: ScriptedPolicy(env, "load_first")}
    if args.task == "min_collapse":
        policies["scripted wet_first"] = lambda env: ScriptedPolicy(env, "wet_first")
    policies["PPO"] = ppo_policy
    eval_seed = 10_000 + args.seed  # episodes unseen in training
    episodes = list(model.ep_info_buffer)
    print(f"task {args.task}: PPO trained {model.num_timesteps} env steps on {args.n_envs} specimens ({args.vec}) in "
          f"{train_s:.0f} s ({args.timesteps / train_s:.0f} steps/s); last {len(episodes)} training episodes: mean "
          f"return {np.mean([e['r'] for e in episodes]) if episodes else float('nan'):.3f}, mean length "
          f"{np.mean([e['l'] for e in episodes]) if episodes else float('nan'):.1f}; "
          f"evaluation over {args.eval_episodes} episodes")
    print(f"{'policy':22s} {'return':>14s} {'success':>8s} {'collapse':>9s}  episode ends")
    for name, pol in policies.items():
        r = evaluate(make_env, pol, args.eval_episodes, eval_seed)
        print(f"{name:22s} {r['return']:7.3f} +- {r['return_std']:5.3f} {r['success']:8.0%} "
              f"{r['collapse_strain']:9.4f}  {r['ends']}")


if __name__ == "__main__":
    main()
