"""Throughput of ``dem_lab/WettingPath-v0`` at its default fidelity (docs/benchmarks.md, "Environment").

Runs a policy through

* one single env, stepped ``--steps`` times (resets included), and
* the native vector env with ``--num-envs`` specimens, stepped ``--steps`` times per specimen,

after a warm-up that fills the Numba cache and the per-process initial-state cache. Wall-clock
rates depend on what else runs on the machine; steps per CPU second (process time, all threads)
do not, and with one Numba thread they are the rate of an idle core. Policies:
``random`` (seeded uniform actions: large increments, short episodes that mostly end at the
stress-ratio interlock at low stress) and ``scripted`` (``dem_lab.envs.baselines.ScriptedPolicy``:
load to the goal, then wet; every episode runs to its goal through the collapse). Prints env
steps per second, DEM steps per env step and how episodes ended; ``--json`` writes them.

    python benchmarks/env_throughput.py                          # both policies, default fidelity
    python benchmarks/env_throughput.py --policy scripted --n 150 --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import time

import gymnasium as gym
import numpy as np
from dem_lab.envs.baselines import ScriptedPolicy  # importing dem_lab registers the env

from dem_lab.bench.machine import machine_info


def _policy(name, env, rng):
    if name == "scripted":
        return ScriptedPolicy(env)
    return lambda obs: rng.uniform(-1, 1, 3).astype(np.float32)


def single(policy: str, steps: int, seed: int, **kw) -> dict:
    env = gym.make("dem_lab/WettingPath-v0", **kw)
    act = _policy(policy, env, np.random.default_rng(seed))
    obs, _ = env.reset(seed=seed)
    for _ in range(10):  # warm-up
        obs, _, te, tr, _ = env.step(act(obs))
        if te or tr:
            obs, _ = env.reset()
    obs, _ = env.reset(seed=seed + 1)
    ends, dem, t0, c0 = {}, 0, time.perf_counter(), time.process_time()
    for _ in range(steps):
        obs, _, te, tr, info = env.step(act(obs))
        dem += info["dem_steps"]
        if te or tr:
            key = "error" if "error" in info else info.get("failure")
            key = key or ("success" if info["is_success"] else "truncated")
            ends[key] = ends.get(key, 0) + 1
            obs, _ = env.reset()
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"env_steps_per_s": steps / dt, "env_steps_per_cpu_s": steps / cpu, "dem_steps_per_env_step": dem / steps,
            "episode_ends": ends}


def vector(policy: str, num_envs: int, steps: int, seed: int, **kw) -> dict:
    envs = gym.make_vec("dem_lab/WettingPath-v0", num_envs=num_envs, **kw)
    act = _policy(policy, envs, np.random.default_rng(seed))
    obs, _ = envs.reset(seed=seed)
    for _ in range(10):  # warm-up
        obs, *_ = envs.step(np.stack([act(o) for o in obs]))
    obs, _ = envs.reset(seed=seed + 100)
    dem, ends, t0, c0 = 0, 0, time.perf_counter(), time.process_time()
    for _ in range(steps):
        obs, _, te, tr, info = envs.step(np.stack([act(o) for o in obs]))
        dem += int(np.sum(info.get("dem_steps", 0)))
        ends += int(np.sum(te | tr))
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"env_steps_per_s": num_envs * steps / dt, "env_steps_per_cpu_s": num_envs * steps / cpu,
            "dem_steps_per_env_step": dem / (num_envs * steps),
            "episodes_ended": ends, "type": type(envs).__name__}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400, help="single-env steps (default 400)")
    ap.add_argument("--vector-steps", type=int, default=100, help="vector steps per specimen (default 100)")
    ap.add_argument("--num-envs", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n", type=int, default=None, help="discs per specimen (default: the env's)")
    ap.add_argument("--boundary", choices=("periodic", "walls"), default=None, help="default: the env's")
    ap.add_argument("--task", default="min_collapse")
    ap.add_argument("--policy", choices=("random", "scripted", "both"), default="both")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    kw = {"task": args.task}
    if args.n is not None:
        kw["n"] = args.n
    if args.boundary is not None:
        kw["boundary"] = args.boundary
    res = {**machine_info(), "env_kwargs": kw}
    for policy in ("random", "scripted") if args.policy == "both" else (args.policy,):
        r = res[policy] = {"single": single(policy, args.steps, args.seed, **kw),
                           "vector": vector(policy, args.num_envs, args.vector_steps, args.seed, **kw)}
        print(f"{policy:8s} single env: {r['single']['env_steps_per_s']:.1f} env steps/s "
              f"({r['single']['env_steps_per_cpu_s']:.1f} per CPU second), "
              f"{r['single']['dem_steps_per_env_step']:.0f} DEM steps per env step, ends {r['single']['episode_ends']}")
        print(f"{policy:8s} vector env ({args.num_envs} specimens, {r['vector']['type']}): "
              f"{r['vector']['env_steps_per_s']:.1f} env steps/s in total "
              f"({r['vector']['env_steps_per_cpu_s']:.1f} per CPU second), "
              f"{r['vector']['dem_steps_per_env_step']:.0f} DEM steps per env step")
    res["load_average_after"] = [round(v, 2) for v in os.getloadavg()]
    print(f"{res['cpu']}, {res['numba_threads']} Numba threads, load average {res.get('load_average')} -> "
          f"{res['load_average_after']}, {res['date']}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2)


if __name__ == "__main__":
    main()
