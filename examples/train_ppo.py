"""Train PPO on ``dem_lab/WettingPath-v0`` on some specimens and compare it with baselines on others.

Needs the ``rl`` extra (Stable-Baselines3 and PyTorch)::

    pip install -e ".[rl]"
    NUMBA_NUM_THREADS=1 python examples/train_ppo.py --json ppo.json --curve ppo_curve.png
    NUMBA_NUM_THREADS=1 python examples/train_ppo.py --timesteps 512 --n-envs 4 --n-steps 64 --eval-every 256
    python examples/train_ppo.py --train-seeds 0-11 --eval-seeds 20-27 --n 200 --env max_dem_steps=80000

PPO trains on the *training* specimens (``--train-seeds``, the env's ``specimen_seeds`` during
training: each reset draws one of them) and is evaluated on *held-out* specimens
(``--eval-seeds``, disjoint from the training ones). On every held-out specimen each policy -
uniform random actions, the scripted lab paths ``load_first``, ``wet_first`` and ``surcharge_first``
(``dem_lab.envs.baselines``) and the trained PPO policy (deterministic) - plays one episode,
reset with the same episode seed (``--episode-seed`` + index) and ``options={"specimen_seed":
s}``. The env's random generator only draws the specimen, so a deterministic policy's episode
depends on the specimen alone; the random policy draws its actions from a generator seeded with
the episode seed. The table gives, over the held-out specimens, the mean return and the mean
collapse strain (``info["collapse_strain"]``: the contractive volumetric strain accumulated in
the steps that lowered the suction, envs/tasks.py) with 95 % Student-t intervals, the success
rate and how the episodes ended.

Training steps the specimens together through ``SB3VecEnv`` (``dem_lab.envs.sb3``) with
observations and rewards normalised by ``VecNormalize``. The training curve is each training
episode's return (``info["episode"]`` of the adapter) over the timestep at which it ended, plus
held-out evaluations of the deterministic policy before training, every ``--eval-every``
timesteps (between PPO updates, so at the next multiple of ``--n-envs`` x ``--n-steps``) and
after training (that last one is the table's PPO row); their time is not counted as training
time. Training reports total timesteps, wall time, CPU time and env steps per second; run it with
``NUMBA_NUM_THREADS=1`` for one core (the script sets ``torch.set_num_threads(1)``).

``--env KEY=VALUE`` (repeatable; values are Python literals, else strings) and the shortcuts
``--n`` and ``--boundary`` pass keywords to the env's configuration (``EnvConfig``), which refuses
keywords it does not have, before any training.
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import sys
import time

import gymnasium as gym
import numpy as np
from dem_lab.envs.baselines import ScriptedPolicy  # importing dem_lab registers the env
from dem_lab.envs.evaluation import disjoint_seed_sets, finite_or_none, markdown_table, run_episodes, summarise

ENV_ID = "dem_lab/WettingPath-v0"


# -- command line ------------------------------------------------------------------------------------
def parse_env_keywords(pairs) -> dict:
    """``["boundary=periodic", "n=120"]`` -> ``{"boundary": "periodic", "n": 120}`` (Python literals, else strings)."""
    out = {}
    for pair in pairs or ():
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--env {pair!r}: must be KEY=VALUE")
        try:
            out[key.strip()] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[key.strip()] = value
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="min_collapse", choices=("min_collapse", "target_void_ratio", "avoid_failure"))
    ap.add_argument("--train-seeds", default="0-7", help="training specimen seeds, e.g. 0-7 or 0,1,5-7")
    ap.add_argument("--eval-seeds", default="8-15", help="held-out specimen seeds (disjoint from the training ones)")
    ap.add_argument("--timesteps", type=int, default=32_768, help="PPO training budget in env steps")
    ap.add_argument("--n-envs", type=int, default=8, help="specimens trained on together")
    ap.add_argument("--n-steps", type=int, default=128, help="PPO rollout length per env (update every n-envs x this)")
    ap.add_argument("--eval-every", type=int, default=4096,
                    help="held-out PPO evaluation before, every this many timesteps of, and after training (0: none)")
    ap.add_argument("--n", type=int, default=None, help="discs per specimen (default: the env's)")
    ap.add_argument("--boundary", default=None, help="the env's boundary keyword, where its config has one")
    ap.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                    help="any further env keyword (repeatable), e.g. --env max_dem_steps=30000")
    ap.add_argument("--episode-seed", type=int, default=10_000, help="first episode seed of the evaluation")
    ap.add_argument("--seed", type=int, default=0, help="seed of PPO and of the training envs")
    ap.add_argument("--json", default=None, help="write the table, the curve and the cost here")
    ap.add_argument("--curve", default=None, help="write the training curve here (PNG)")
    ap.add_argument("--save", default=None, help="write the trained model (and VecNormalize stats) here")
    ap.add_argument("--time-budget", type=float, default=None, metavar="S",
                    help="stop training after this many seconds of training wall time (held-out evaluations not "
                         "counted), at the end of the rollout that passes it; default: no limit")
    ppo = ap.add_argument_group("PPO settings (Stable-Baselines3 names)")
    ppo.add_argument("--gamma", type=float, default=0.99, help="discount factor (default 0.99)")
    ppo.add_argument("--learning-rate", type=float, default=3e-4)
    ppo.add_argument("--batch-size", type=int, default=256, help="minibatch size (at most n-envs x n-steps)")
    ppo.add_argument("--n-epochs", type=int, default=10)
    ppo.add_argument("--ent-coef", type=float, default=0.0)
    ppo.add_argument("--log-std-init", type=float, default=0.0,
                     help="initial log standard deviation of the Gaussian policy (0: std 1 on actions in [-1, 1])")
    return ap


def env_keywords(args) -> dict:
    """The env keywords of the command line (``--n``, ``--boundary``, ``--env``), validated by ``EnvConfig``."""
    from dem_lab.envs.config import EnvConfig

    kw = {"task": args.task, **parse_env_keywords(args.env)}
    if args.n is not None:
        kw["n"] = args.n
    if args.boundary is not None:
        kw["boundary"] = args.boundary
    for key, option in (("specimen_seeds", "--train-seeds / --eval-seeds"), ("task", "--task")):
        if key in parse_env_keywords(args.env):
            raise ValueError(f"--env {key}=...: set by the script (use {option})")
    for name in ("timesteps", "n_envs", "n_steps", "batch_size", "n_epochs"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} = {getattr(args, name)}: must be >= 1")
    if not 0.0 < args.gamma <= 1.0:
        raise ValueError(f"--gamma = {args.gamma}: must be in (0, 1]")
    if not args.learning_rate > 0.0:
        raise ValueError(f"--learning-rate = {args.learning_rate}: must be > 0")
    if args.ent_coef < 0.0:
        raise ValueError(f"--ent-coef = {args.ent_coef}: must be >= 0")
    if args.time_budget is not None and not args.time_budget > 0.0:
        raise ValueError(f"--time-budget = {args.time_budget}: must be > 0 s")
    if args.eval_every < 0:
        raise ValueError(f"--eval-every = {args.eval_every}: must be >= 0 (0: no held-out curve)")
    EnvConfig.from_keywords(kw)  # a keyword the env does not have is named here, before any training
    return kw


# -- evaluation ----------------------------------------------------------------------------------
# -- training ------------------------------------------------------------------------------------
def machine() -> dict:
    """The bench machine record (``dem_lab.bench.machine``) with the versions and threads of PyTorch and SB3."""
    import stable_baselines3
    import torch

    from dem_lab.bench.machine import machine_info

    return {**machine_info(), "torch_threads": torch.get_num_threads(),
            "stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__}


def train(args, kw, train_seeds, eval_seeds):
    """PPO on the training specimens; returns ``(model, venv, curve, cost)``."""
    import torch
    from dem_lab.envs.sb3 import SB3VecEnv
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)
    train_env = SB3VecEnv(gym.make_vec(ENV_ID, num_envs=args.n_envs, specimen_seeds=train_seeds, **kw))
    train_env.seed(args.seed)
    venv = VecNormalize(train_env, gamma=args.gamma)
    model = PPO("MlpPolicy", venv, n_steps=args.n_steps, batch_size=min(args.batch_size, args.n_steps * args.n_envs),
                n_epochs=args.n_epochs, learning_rate=args.learning_rate, gamma=args.gamma, ent_coef=args.ent_coef,
                policy_kwargs={"log_std_init": args.log_std_init}, seed=args.seed, verbose=0)
    eval_env = gym.make(ENV_ID, specimen_seeds=eval_seeds, **kw)
    curve = {"episodes": [], "held_out": []}
    eval_clock = {"wall": 0.0, "cpu": 0.0}

    def held_out_now():
        w0, c0 = time.perf_counter(), time.process_time()
        s = summarise(run_episodes(eval_env, lambda _: ppo_actor(model, venv), eval_seeds, args.episode_seed))
        curve["held_out"].append({"timesteps": int(model.num_timesteps), "return": s["return"],
                                  "collapse_strain": s["collapse_strain"], "success": s["success"]})
        eval_clock["wall"] += time.perf_counter() - w0
        eval_clock["cpu"] += time.process_time() - c0

    class Curve(BaseCallback):
        next_eval = 0
        over_budget = False

        def _on_rollout_end(self) -> None:
            spent = time.perf_counter() - w0 - eval_clock["wall"]
            self.over_budget = args.time_budget is not None and spent >= args.time_budget

        def _on_rollout_start(self) -> None:
            # between PPO updates: the policy evaluated is the one the next rollout uses
            if args.eval_every and self.num_timesteps >= self.next_eval:
                held_out_now()
                self.next_eval = self.num_timesteps + args.eval_every

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:
                    curve["episodes"].append({"timesteps": int(self.num_timesteps), "return": info["episode"]["r"],
                                              "length": info["episode"]["l"],
                                              "collapse_strain": float(info.get("collapse_strain", math.nan))})
            return not self.over_budget

    w0, c0 = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=args.timesteps, callback=Curve())
    wall, cpu = time.perf_counter() - w0 - eval_clock["wall"], time.process_time() - c0 - eval_clock["cpu"]
    if args.eval_every:
        held_out_now()  # the final policy (the table's PPO row, on the same specimens and seeds)
    venv.training = False
    cost = {"timesteps": int(model.num_timesteps), "n_envs": args.n_envs, "n_steps": args.n_steps,
            "time_budget_s": args.time_budget, "stopped_by_time_budget": args.time_budget is not None and
            model.num_timesteps < args.timesteps,
            "ppo": {k: getattr(args, k) for k in ("gamma", "learning_rate", "batch_size", "n_epochs", "ent_coef",
                                                 "log_std_init")},
            "train_wall_s": wall, "train_cpu_s": cpu, "env_steps_per_s": model.num_timesteps / wall,
            "held_out_evaluations": len(curve["held_out"]), "held_out_eval_wall_s": eval_clock["wall"],
            "held_out_eval_cpu_s": eval_clock["cpu"], "training_episodes": len(curve["episodes"])}
    return model, venv, curve, cost


def ppo_actor(model, venv):
    return lambda obs: model.predict(venv.normalize_obs(obs[None]), deterministic=True)[0][0]


def plot_curve(curve: dict, baselines: dict, path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_r, ax_c) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    ep = curve["episodes"]
    if ep:
        t = np.array([e["timesteps"] for e in ep])
        r = np.array([e["return"] for e in ep])
        ax_r.plot(t, r, ".", ms=3, alpha=0.35, color="0.5", label="training episode (training specimens)")
        w = min(50, len(r))
        ax_r.plot(t[w - 1:], np.convolve(r, np.ones(w) / w, "valid"), color="k", label=f"running mean of {w}")
        ax_c.plot(t, [e["collapse_strain"] for e in ep], ".", ms=3, alpha=0.35, color="0.5")
    for ax, key in ((ax_r, "return"), (ax_c, "collapse_strain")):
        ho = curve["held_out"]
        if ho:
            ts = [h["timesteps"] for h in ho]
            m = np.array([h[key]["mean"] for h in ho])
            err = np.array([[h[key]["mean"] - h[key]["low"], h[key]["high"] - h[key]["mean"]] for h in ho]).T
            ax.errorbar(ts, m, yerr=np.nan_to_num(err), fmt="o-", color="C0", capsize=3,
                        label="PPO on held-out specimens (mean, 95 % CI)")
        for k, (name, res) in enumerate(baselines.items()):
            ax.axhline(res[key]["mean"], ls="--", color=f"C{k + 1}", label=f"{name}, held-out mean")
    ax_r.set_ylabel("episode return")
    ax_c.set_ylabel("collapse strain (volumetric, on wetting)")
    ax_c.set_xlabel("PPO timesteps (env steps)")
    ax_r.set_title(title, fontsize=9)
    ax_r.legend(fontsize=7, loc="best", framealpha=0.85)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        train_seeds, eval_seeds = disjoint_seed_sets(args.train_seeds, args.eval_seeds)
        kw = env_keywords(args)
    except ValueError as exc:
        parser.error(str(exc))
    if len(eval_seeds) < 2:
        print("warning: fewer than 2 held-out specimens, no confidence interval", file=sys.stderr)

    model, venv, curve, cost = train(args, kw, train_seeds, eval_seeds)
    if args.save:
        model.save(args.save)
        venv.save(args.save + ".vecnormalize.pkl")

    env = gym.make(ENV_ID, specimen_seeds=eval_seeds, **kw)

    def random_actor(seed):
        rng = np.random.default_rng(seed)
        return lambda obs: rng.uniform(-1, 1, 3).astype(np.float32)

    policies = {"random": random_actor, "scripted load_first": lambda _: ScriptedPolicy(env, "load_first")}
    if args.task != "target_void_ratio":
        policies["scripted wet_first"] = lambda _: ScriptedPolicy(env, "wet_first")
        policies["scripted surcharge_first"] = lambda _: ScriptedPolicy(env, "surcharge_first")
    policies["PPO (deterministic)"] = lambda _: ppo_actor(model, venv)
    results = {name: summarise(run_episodes(env, act_for, eval_seeds, args.episode_seed))
               for name, act_for in policies.items()}

    header = (f"task {args.task}, env keywords {kw}; PPO trained on specimens {list(train_seeds)}, evaluated on "
              f"held-out specimens {list(eval_seeds)} (episode seeds {args.episode_seed}..."
              f"{args.episode_seed + len(eval_seeds) - 1})")
    print(header)
    print(f"training: {cost['timesteps']} timesteps on {cost['n_envs']} envs, {cost['train_wall_s']:.0f} s wall, "
          f"{cost['train_cpu_s']:.0f} s CPU, {cost['env_steps_per_s']:.1f} env steps/s "
          f"({cost['training_episodes']} training episodes; {cost['held_out_evaluations']} held-out evaluations took "
          f"{cost['held_out_eval_wall_s']:.0f} s more)")
    print()
    print(markdown_table(results, len(eval_seeds)))
    if args.curve:
        baselines = {k: v for k, v in results.items() if not k.startswith("PPO")}
        plot_curve(curve, baselines, args.curve, f"PPO on {args.task}: trained on {list(train_seeds)}, "
                   f"held out {list(eval_seeds)}")
    if args.json:
        doc = {"task": args.task, "env_keywords": kw, "train_seeds": list(train_seeds), "eval_seeds": list(eval_seeds),
               "episode_seed": args.episode_seed, "ppo_seed": args.seed, "command": sys.argv, "cost": cost,
               "machine": machine(), "results": results, "curve": curve}
        with open(args.json, "w") as f:
            json.dump(finite_or_none(doc), f, indent=1, default=str)


if __name__ == "__main__":
    main()
