"""Collapse strain of each specimen seed on a scripted path of ``dem_lab/WettingPath-v0`` (docs/envs.md).

One scripted episode (``dem_lab.envs.baselines.ScriptedPolicy``, ``--order``) per specimen seed, the
env restricted to that seed (``specimen_seeds=(seed,)``, ``reset(seed=0)``); prints per seed the
collapse strain accumulated while wetting (``info["collapse_strain"]``, contractive volumetric strain),
the DEM steps and env steps of the episode, how it ended and its wall and CPU time, and writes them
with the machine's description to ``--json``. Env keywords go in as ``--env KEY=VALUE`` (Python
literals: ``--env n=150 --env boundary='"walls"'``)::

    python benchmarks/env_seed_collapse.py --seeds 0-7 --json out.json
"""

from __future__ import annotations

import argparse
import ast
import json
import time

import gymnasium as gym
from dem_lab.envs.baselines import ScriptedPolicy  # importing dem_lab registers the env

from dem_lab.bench.machine import machine_info


def seed_range(text: str) -> list[int]:
    """``"0-7"`` or ``"0,3,5"`` -> the seeds."""
    out = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def episode(seed: int, order: str, env_kw: dict) -> dict:
    env = gym.make("dem_lab/WettingPath-v0", specimen_seeds=(seed,), **env_kw)
    policy = ScriptedPolicy(env, order)
    t0, c0 = time.perf_counter(), time.process_time()
    obs, info = env.reset(seed=0)
    dem0 = env.unwrapped._episode.cell.sim.step_count
    steps, end = 0, "running"
    while True:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        steps += 1
        if terminated or truncated:
            end = info.get("failure") or ("success" if info.get("is_success") else
                                          "terminated" if terminated else "truncated")
            break
    dem = env.unwrapped._episode.cell.sim.step_count - dem0
    return {"seed": seed, "collapse_strain": float(info["collapse_strain"]), "env_steps": steps, "dem_steps": int(dem),
            "end": str(end), "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0-7")
    ap.add_argument("--order", default="load_first", choices=("load_first", "wet_first"))
    ap.add_argument("--env", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    env_kw = {k: ast.literal_eval(v) for k, _, v in (e.partition("=") for e in args.env)}
    rows = [episode(s, args.order, env_kw) for s in seed_range(args.seeds)]
    for r in rows:
        print(f"seed {r['seed']}: collapse strain {r['collapse_strain']:.4f}, {r['env_steps']} env steps, "
              f"{r['dem_steps']} DEM steps, {r['end']}, {r['wall_s']:.1f} s wall")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"order": args.order, "env": {k: repr(v) for k, v in env_kw.items()}, "episodes": rows,
                       **machine_info()}, f, indent=1)


if __name__ == "__main__":
    main()
