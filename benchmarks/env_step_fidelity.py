"""What an env step of ``dem_lab/WettingPath-v0`` may be: the collapse and the cost of each candidate.

An env step holds the commanded net stresses until the cell is at rest by the env's equilibrium
test (stress within ``stress_tol``, unbalanced force ratio below ``unbalanced_tol``), the periodic
cell or the walls straining at most at inertial number ``inertial_number`` under the stress servo
(``servo_gain``, ``servo_integral_gain``, ``servo_interval``); docs/envs.md, "What an env step is".
Each ``--variant NAME:KEY=VALUE,...`` changes those fields of the env's fidelity
(``dem_lab.envs.config.FAST``; ``max_dem_steps`` goes to the env); the first variant is the
reference the others are paired with. For every scripted path (``--orders``) and variant it plays
one episode per specimen seed and prints the mean collapse strain, its paired difference from the
reference with a 95 % Student-t interval over the seeds, the specimen-to-specimen sd, the mean
return and the DEM steps per env step (which do not depend on the machine); the env steps per
second include building each variant's initial states. ``--json`` keeps every episode::

    python benchmarks/env_step_fidelity.py --seeds 0-7 --variant fast: \
        --variant i2e-2:inertial_number=2e-2 --variant ub05:unbalanced_tol=0.05 --json out.json
"""

from __future__ import annotations

import argparse
import ast
import json
import time
from dataclasses import replace

import gymnasium as gym
import numpy as np
from dem_lab.envs.baselines import ScriptedPolicy
from dem_lab.envs.config import FAST, EnvConfig
from dem_lab.envs.evaluation import interval, parse_seeds, run_episodes

from dem_lab.bench.machine import machine_info
from dem_lab.cell import Fidelity

#: variant keys that are env keywords, not fields of the fidelity
ENV_KEYS = ("max_dem_steps",)


def parse_variant(text: str) -> tuple[str, dict, Fidelity, dict]:
    """``"name:key=value,key=value"`` -> ``(name, changes, fidelity, env keywords)``; an empty list after
    the colon is FAST. Values are Python literals; a malformed item, an unknown key or a bad value is a
    ``ValueError`` naming it, raised before any variant runs."""
    name, sep, body = text.partition(":")
    if not sep or not name:
        raise ValueError(f"--variant {text!r}: must be NAME:KEY=VALUE,... (NAME: alone for FAST)")
    changes = {}
    for item in filter(None, body.split(",")):
        key, eq, value = item.partition("=")
        if not eq:
            raise ValueError(f"--variant {text!r}: {item!r} must be KEY=VALUE")
        try:
            changes[key.strip()] = ast.literal_eval(value.strip())
        except (ValueError, SyntaxError):
            raise ValueError(f"--variant {text!r}: the value of {item!r} is not a number") from None
    fields = {k: v for k, v in changes.items() if k not in ENV_KEYS}
    unknown = sorted(set(fields) - set(Fidelity.__dataclass_fields__))
    if unknown:
        raise ValueError(f"--variant {text!r}: {unknown} not a Fidelity field or one of {ENV_KEYS}")
    env_kw = {k: v for k, v in changes.items() if k in ENV_KEYS}
    EnvConfig.from_keywords(env_kw)  # a bad max_dem_steps is named here
    return name, changes, replace(FAST, **fields), env_kw  # Fidelity checks its own bounds


def play(fidelity: Fidelity, env_kw: dict, order: str, seeds, n: int | None = None) -> dict:
    """One episode per seed on the path ``order`` at ``fidelity`` (``n`` discs, default the env's; the
    env keywords ``env_kw``): per-seed rows (``dem_lab.envs.evaluation.run_episodes``), rates."""
    env = gym.make("dem_lab/WettingPath-v0", fidelity=fidelity, specimen_seeds=tuple(seeds),
                   **env_kw, **({"n": n} if n is not None else {}))
    t0 = time.perf_counter()
    rows = run_episodes(env, lambda _: ScriptedPolicy(env, order), seeds, episode_seed=0)
    wall = time.perf_counter() - t0
    steps = sum(r["steps"] for r in rows)
    return {"episodes": rows, "env_steps": steps, "wall_s": wall, "env_steps_per_s": steps / wall,
            "dem_steps_per_env_step": sum(r["dem_steps"] for r in rows) / steps}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0-7")
    ap.add_argument("--orders", default="load_first,surcharge_first,wet_first")
    ap.add_argument("--variant", action="append", required=True, metavar="NAME:KEY=VALUE,...")
    ap.add_argument("--n", type=int, default=None, help="discs per specimen (default: the env's)")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    try:
        variants = [parse_variant(v) for v in args.variant]
    except ValueError as exc:
        ap.error(str(exc))
    out = {"seeds": list(seeds), "n": args.n, "variants": {v[0]: v[1] for v in variants}, "results": {},
           **machine_info()}
    for order in args.orders.split(","):
        ref = None
        for name, _, fidelity, env_kw in variants:
            res = play(fidelity, env_kw, order, seeds, args.n)
            cs = np.array([e["collapse_strain"] for e in res["episodes"]])
            ret = np.array([e["return"] for e in res["episodes"]])
            res["collapse_strain"], res["return"] = interval(cs), interval(ret)
            res["collapse_sd"] = float(cs.std(ddof=1)) if cs.size > 1 else float("nan")
            if ref is None:
                ref = (cs, ret)
            else:
                res["collapse_minus_ref"], res["return_minus_ref"] = interval(cs - ref[0]), interval(ret - ref[1])
            out["results"][f"{order}/{name}"] = res
            d = res.get("collapse_minus_ref")
            diff = f", minus ref {d['mean']:+.4f} [{d['low']:+.4f}, {d['high']:+.4f}]" if d else ""
            print(f"{order:16s} {name:10s} collapse {res['collapse_strain']['mean']:.4f} (sd {res['collapse_sd']:.4f})"
                  f"{diff}; return {res['return']['mean']:+.3f}; {res['dem_steps_per_env_step']:.0f} DEM steps/env "
                  f"step; {res['env_steps_per_s']:.1f} env steps/s", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
