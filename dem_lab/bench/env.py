"""Throughput of ``dem_lab/WettingPath-v0`` at its default fidelity (``dem-lab bench env``).

Runs a policy through

* one single env, stepped ``--steps`` times (resets included), and
* the native vector env with ``--num-envs`` specimens (default 16), stepped ``--vector-steps``
  times per specimen,

after a warm-up that fills the Numba cache and the per-process initial-state cache. Wall-clock
rates depend on what else runs on the machine; steps per CPU second (process time, all threads)
much less. Policies: ``scripted`` (default; ``dem_lab.envs.baselines.ScriptedPolicy``: load to the
goal, then wet; every episode runs to its goal through the collapse) and ``random`` (seeded
uniform actions: large increments, short episodes that mostly end at the stress-ratio
interlock at low stress).

Before/after: ``--against PYTHON`` names the interpreter of another installation of dem-lab
(for instance an older commit's checkout with its own venv). The measurement then runs in
subprocesses, ``--turns`` times in turns, this installation and that one, and the ratio of the
medians (this / that) is reported, so both see the same load. The measuring code is this file,
run as a script by either interpreter: it uses only Gymnasium, NumPy and the env's public API.

    dem-lab bench env --json
    dem-lab bench env --against /path/to/old/.venv/bin/python --turns 3 --json
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time

ENV_ID = "dem_lab/WettingPath-v0"
POLICIES = ("scripted", "random")


def _policy(name, env, rng):
    import numpy as np

    if name == "scripted":
        from dem_lab.envs.baselines import ScriptedPolicy

        return ScriptedPolicy(env)
    return lambda obs: rng.uniform(-1, 1, 3).astype(np.float32)


def single(policy: str, steps: int, seed: int, **kw) -> dict:
    """``steps`` steps of one env (resets included) after 10 warm-up steps: rates and episode ends."""
    import gymnasium as gym
    import numpy as np

    import dem_lab.envs  # noqa: F401  registers the env ids

    env = gym.make(ENV_ID, **kw)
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
    """``steps`` steps of the native vector env of ``num_envs`` specimens after 10 warm-up steps."""
    import gymnasium as gym
    import numpy as np

    import dem_lab.envs  # noqa: F401

    envs = gym.make_vec(ENV_ID, num_envs=num_envs, **kw)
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
            "dem_steps_per_env_step": dem / (num_envs * steps), "episodes_ended": ends, "type": type(envs).__name__}


def measure(policy: str, steps: int, vector_steps: int, num_envs: int, seed: int, env_kwargs: dict) -> dict:
    """:func:`single` and :func:`vector` in this process, with the load average after."""
    out = {"single": single(policy, steps, seed, **env_kwargs),
           "vector": vector(policy, num_envs, vector_steps, seed, **env_kwargs)}
    out["load_average_after"] = list(os.getloadavg())
    return out


def measure_with(python: str, setting: dict) -> dict:
    """:func:`measure` of ``setting`` in a subprocess of the interpreter ``python`` (this file as a script)."""
    run = subprocess.run([python, os.path.abspath(__file__), json.dumps(setting)], capture_output=True, text=True)
    if run.returncode != 0:
        raise RuntimeError(f"bench env under {python}: exit {run.returncode}: {run.stderr.strip()[-2000:]}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def side_by_side(setting: dict, against: str, turns: int) -> dict:
    """``turns`` turns of this installation then ``against``'s; per side the runs and the medians."""
    runs = {"this": [], "against": []}
    for _ in range(turns):
        runs["this"].append(measure_with(sys.executable, setting))
        runs["against"].append(measure_with(against, setting))
    med = {side: {kind: statistics.median(r[kind]["env_steps_per_s"] for r in rs) for kind in ("single", "vector")}
           for side, rs in runs.items()}
    return {"runs": runs, "median_env_steps_per_s": med,
            "ratio": {kind: med["this"][kind] / med["against"][kind] for kind in ("single", "vector")}}


def check_arguments(args) -> None:
    from dem_lab import bounds as B

    for name, bound in (("steps", B.STEPS), ("vector_steps", B.STEPS), ("seed", B.SEED)):
        bound.check(name, getattr(args, name))
    B.NUM_ENVS.check("num_envs", args.num_envs)
    B.REPEATS.check("turns", args.turns)


def add_arguments(p) -> None:
    p.add_argument("--steps", type=int, default=200, help="single-env steps (default 200)")
    p.add_argument("--vector-steps", type=int, default=25, help="vector steps per specimen (default 25)")
    p.add_argument("--num-envs", type=int, default=16, help="specimens of the vector env (default 16)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n", type=int, default=None, help="discs per specimen (default: the env's)")
    p.add_argument("--boundary", choices=("periodic", "walls"), default=None, help="default: the env's")
    p.add_argument("--task", default="min_collapse")
    p.add_argument("--policy", choices=POLICIES, default="scripted")
    p.add_argument("--against", default=None, metavar="PYTHON",
                   help="interpreter of another dem-lab installation: measure both in turns, report the ratio")
    p.add_argument("--turns", type=int, default=3, help="turns of each side with --against (default 3)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def main(args) -> int:
    from .machine import machine_info

    check_arguments(args)
    kw = {"task": args.task, **({"n": args.n} if args.n is not None else {}),
          **({"boundary": args.boundary} if args.boundary is not None else {})}
    setting = {"policy": args.policy, "steps": args.steps, "vector_steps": args.vector_steps,
               "num_envs": args.num_envs, "seed": args.seed, "env_kwargs": kw}
    out = {"benchmark": "env", **setting, **machine_info()}
    if args.against:
        both = side_by_side(setting, args.against, args.turns)
        out.update(both, against=args.against, turns=args.turns,
                   single_env_steps_per_s=both["median_env_steps_per_s"]["this"]["single"],
                   vector_env_steps_per_s=both["median_env_steps_per_s"]["this"]["vector"])
    else:
        res = measure(**setting)
        out.update(res, single_env_steps_per_s=res["single"]["env_steps_per_s"],
                   vector_env_steps_per_s=res["vector"]["env_steps_per_s"])
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"env {ENV_ID} {kw}, {args.policy} policy: single {out['single_env_steps_per_s']:.1f} env steps/s, "
          f"vector of {args.num_envs} {out['vector_env_steps_per_s']:.1f} env steps/s in all")
    if args.against:
        r = out["ratio"]
        print(f"  against {args.against}: single {r['single']:.2f}x, vector {r['vector']:.2f}x "
              f"(medians of {args.turns} turns each)")
    print(f"  {out['cpu']}, load average {out['load_average'][0]:.2f}, {out['date']}")
    return 0


if __name__ == "__main__":  # a side of --against: one measurement, the setting as JSON in argv[1]
    print(json.dumps(measure(**json.loads(sys.argv[1]))))
