"""Baselines of task ``min_collapse`` on held-out specimens: random, the scripted paths and CMA-ES.

Policies (``dem_lab.envs.baselines``, ``dem_lab.envs.optimise``): uniform random actions (seeded
with the episode seed), the scripted ``load_first``, ``wet_first`` and ``surcharge_first`` (load to
``--surcharge`` times the goal stresses, wet, unload to the goal), and the path CMA-ES found on
the *training* specimens (``--train-seeds``; ``--generations`` x ``--popsize`` candidate paths,
each one episode per training specimen). Every policy then plays one episode on each *held-out*
specimen (``--eval-seeds``, disjoint from the training ones) with the same episode seeds; the
table gives mean return and collapse strain with 95 % Student-t intervals over the specimens,
the success rate and the episode ends (``dem_lab.envs.evaluation``). Needs the ``opt`` extra
(``cma``) for the CMA-ES row.

    python benchmarks/env_baselines.py --train-seeds 0-3 --eval-seeds 8-15 --json baselines.json
    python benchmarks/env_baselines.py --n 40 --train-seeds 0 --eval-seeds 8,9 --generations 1 --popsize 2
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np
from dem_lab.envs.baselines import SURCHARGE, PathPolicy, ScriptedPolicy  # importing dem_lab registers the env
from dem_lab.envs.evaluation import disjoint_seed_sets, finite_or_none, markdown_table, run_episodes, summarise
from dem_lab.envs.optimise import optimise

from dem_lab.bench.machine import machine_info

ENV_ID = "dem_lab/WettingPath-v0"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train-seeds", default="0-3", help="specimens CMA-ES optimises on (default 0-3)")
    ap.add_argument("--eval-seeds", default="8-15", help="held-out specimens (default 8-15)")
    ap.add_argument("--episode-seed", type=int, default=0)
    ap.add_argument("--generations", type=int, default=6, help="CMA-ES generations (default 6)")
    ap.add_argument("--popsize", type=int, default=6, help="CMA-ES candidates per generation (default 6)")
    ap.add_argument("--seed", type=int, default=0, help="CMA-ES seed")
    ap.add_argument("--surcharge", type=float, default=SURCHARGE, help="surcharge_first's factor on the goal")
    ap.add_argument("--n", type=int, default=None, help="discs per specimen (default: the env's)")
    ap.add_argument("--json", default=None, help="write the results here")
    return ap


def main(argv=None) -> dict:
    args = build_parser().parse_args(argv)
    train_seeds, eval_seeds = disjoint_seed_sets(args.train_seeds, args.eval_seeds)
    kw = {"task": "min_collapse", **({"n": args.n} if args.n is not None else {})}
    t0 = time.perf_counter()
    found = optimise(gym.make(ENV_ID, specimen_seeds=train_seeds, **kw), train_seeds, args.generations,
                     args.popsize, args.seed, args.episode_seed)
    optimise_s = time.perf_counter() - t0
    env = gym.make(ENV_ID, specimen_seeds=eval_seeds, **kw)

    def random_actor(seed):
        rng = np.random.default_rng(seed)
        return lambda obs: rng.uniform(-1, 1, 3).astype(np.float32)

    policies = {"random": random_actor}
    for order in ("load_first", "wet_first", "surcharge_first"):
        policies[f"scripted {order}"] = lambda _, o=order: ScriptedPolicy(env, o, surcharge=args.surcharge)
    policies["CMA-ES path"] = lambda _: PathPolicy(env, *found["waypoint"])
    t1 = time.perf_counter()
    results = {name: summarise(run_episodes(env, act, eval_seeds, args.episode_seed)) for name, act in policies.items()}
    evaluate_s = time.perf_counter() - t1
    w = found["waypoint"]
    print(f"CMA-ES: {found['evaluations']} paths x {len(train_seeds)} training specimens {list(train_seeds)}, "
          f"{found['env_steps']} env steps, {optimise_s:.0f} s; best waypoint sigma1 {w[0]:.1f}, sigma3 {w[1]:.1f}, "
          f"suction {w[2]:.1f} kPa (training mean return {found['train_mean_return']:.3f})")
    print(f"held-out specimens {list(eval_seeds)}: {evaluate_s:.0f} s")
    print(markdown_table(results, len(eval_seeds)))
    doc = {"env_keywords": kw, "train_seeds": list(train_seeds), "eval_seeds": list(eval_seeds),
           "surcharge": args.surcharge, "cma_es": found, "optimise_wall_s": optimise_s, "evaluate_wall_s": evaluate_s,
           "results": results, **machine_info()}
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(finite_or_none(doc), fh, indent=1)
    return doc


if __name__ == "__main__":
    main()
