"""Env steps per second through Stable-Baselines3: ``SB3VecEnv`` over the native vector env against
SB3's ``DummyVecEnv`` over single envs (docs/benchmarks.md, "Environment through SB3").

Both variants train the same PPO (same seed, ``--n-envs`` specimens, ``--n-steps`` per rollout) on
``dem_lab/WettingPath-v0`` at its default fidelity; with the same seed they take the same actions
and see the same episodes (tests/test_envs_sb3.py), so they do the same DEM work. Rounds alternate
which variant goes first, after a warm-up of each. Reported per variant: env steps per second of
rollout collection (a callback times ``collect_rollouts``: env steps plus the policy's forward
passes) and of the whole ``learn`` (with the PPO updates), wall clock and process time.

    python benchmarks/sb3_throughput.py --json benchmarks/results/sb3_throughput.json
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np
from dem_lab.envs.sb3 import SB3VecEnv
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from dem_lab.bench.machine import machine_info

ENV_ID = "dem_lab/WettingPath-v0"


class RolloutClock(BaseCallback):
    """Wall and process seconds spent collecting rollouts."""

    def __init__(self):
        super().__init__()
        self.wall = self.cpu = 0.0

    def _on_rollout_start(self) -> None:
        self._t = (time.perf_counter(), time.process_time())

    def _on_rollout_end(self) -> None:
        self.wall += time.perf_counter() - self._t[0]
        self.cpu += time.process_time() - self._t[1]

    def _on_step(self) -> bool:
        return True


def make(variant: str, n_envs: int, seed: int, kw: dict):
    if variant == "native":
        env = SB3VecEnv(gym.make_vec(ENV_ID, num_envs=n_envs, **kw))
        env.seed(seed)
        return env
    return make_vec_env(lambda: gym.make(ENV_ID, **kw), n_envs=n_envs, seed=seed)


def measure(variant: str, n_envs: int, n_steps: int, rollouts: int, seed: int, kw: dict) -> dict:
    env = make(variant, n_envs, seed, kw)
    model = PPO("MlpPolicy", env, n_steps=n_steps, batch_size=n_steps * n_envs, n_epochs=2, seed=seed, verbose=0)
    clock = RolloutClock()
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=rollouts * n_steps * n_envs, callback=clock)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    steps = model.num_timesteps
    eps = list(model.ep_info_buffer)
    env.close()
    return {"variant": variant, "env_steps": steps, "rollout_steps_per_s": steps / clock.wall,
            "rollout_steps_per_cpu_s": steps / clock.cpu, "learn_steps_per_s": steps / wall,
            "learn_steps_per_cpu_s": steps / cpu, "episodes": len(eps),
            "episode_return_sum": float(sum(e["r"] for e in eps)), "episode_length_sum": int(sum(e["l"] for e in eps))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-envs", type=int, default=8)
    ap.add_argument("--n-steps", type=int, default=64, help="PPO rollout steps per specimen")
    ap.add_argument("--rollouts", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--n", type=int, default=None, help="discs per specimen (default: the env's, 150)")
    ap.add_argument("--max-dem-steps", type=int, default=None, help="DEM step cap per env step (default: the env's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    kw = {**({"n": args.n} if args.n else {}), **({"max_dem_steps": args.max_dem_steps} if args.max_dem_steps else {})}
    for v in ("native", "dummy"):      # warm-up: Numba cache, initial-state cache, torch
        measure(v, args.n_envs, 8, 1, args.seed, kw)
    rows = []
    for r in range(args.rounds):
        for v in (("native", "dummy") if r % 2 == 0 else ("dummy", "native")):
            row = measure(v, args.n_envs, args.n_steps, args.rollouts, args.seed, kw)
            row["round"] = r
            rows.append(row)
            print(f"round {r} {v:6s}: rollout {row['rollout_steps_per_s']:6.1f} env steps/s "
                  f"({row['rollout_steps_per_cpu_s']:6.1f} per CPU s), learn {row['learn_steps_per_s']:6.1f}/s, "
                  f"{row['episodes']} episodes, return sum {row['episode_return_sum']:.4f}", flush=True)
    med = {v: float(np.median([x["rollout_steps_per_s"] for x in rows if x["variant"] == v]))
           for v in ("native", "dummy")}
    ratios = [a["rollout_steps_per_s"] / b["rollout_steps_per_s"] for a, b in
              zip([x for x in rows if x["variant"] == "native"], [x for x in rows if x["variant"] == "dummy"],
                  strict=True)]
    meta = {**machine_info(), "args": vars(args)}
    print(f"median rollout env steps/s: native {med['native']:.1f}, dummy {med['dummy']:.1f}; "
          f"native / dummy per round: {', '.join(f'{x:.2f}' for x in ratios)}")
    print(meta)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"meta": meta, "rows": rows, "ratio_per_round": ratios}, f, indent=1)


if __name__ == "__main__":
    main()
