"""A black-box path optimiser baseline for task ``min_collapse``: CMA-ES over a path's waypoint.

The search space is :class:`~dem_lab.envs.baselines.PathPolicy`'s three numbers, each scaled to
``[0, 1]`` (:func:`waypoint`): the waypoint's mean net stress ``p = (sigma1 + sigma3) / 2`` from
``stress_min`` to ``0.9 stress_max`` kPa, its principal stress ratio ``sigma1 / sigma3`` from 1 to
``0.9 failure_ratio`` (short of the failure interlock), and the suction lowered to on the way, from
0 to the initial suction (kPa). ``load_first``, ``wet_first`` and ``surcharge_first`` are points
of it. The objective is the mean return over the training specimens, one episode each
(:func:`dem_lab.envs.evaluation.run_episodes`), maximised by CMA-ES (Hansen's ``cma`` package, the
``opt`` extra) from the centre of the box with step 0.3, bounded to the box.
"""

from __future__ import annotations

import numpy as np

from .baselines import PathPolicy
from .evaluation import run_episodes


def waypoint(config, x) -> tuple[float, float, float]:
    """``(sigma1, sigma3, suction)`` kPa of the scaled point ``x`` in ``[0, 1]^3`` (module docstring)."""
    x = np.clip(np.asarray(x, float), 0.0, 1.0)
    p = config.stress_min + x[0] * (0.9 * config.stress_max - config.stress_min)
    ratio = 1.0 + x[1] * (0.9 * config.failure_ratio - 1.0)
    sigma3 = 2.0 * p / (1.0 + ratio)
    sigma1 = min(ratio * sigma3, config.stress_max)
    return float(sigma1), float(sigma3), float(x[2] * config.initial_suction)


def optimise(env, train_seeds, generations: int = 6, popsize: int = 6, seed: int = 0, episode_seed: int = 0) -> dict:
    """CMA-ES on ``env`` (task ``min_collapse``) over ``train_seeds``; returns the best waypoint
    found (``sigma1``, ``sigma3``, ``suction`` kPa), its training mean return, every evaluation
    (``history``: waypoint and mean return) and the env steps used."""
    import cma

    cfg = env.unwrapped.config
    es = cma.CMAEvolutionStrategy([0.5, 0.5, 0.5], 0.3, {"bounds": [0.0, 1.0], "popsize": int(popsize),
                                                         "seed": int(seed) + 1, "verbose": -9})
    history, steps = [], 0
    for _ in range(int(generations)):
        xs = es.ask()
        losses = []
        for x in xs:
            w = waypoint(cfg, x)
            episodes = run_episodes(env, lambda _, w=w: PathPolicy(env, *w), train_seeds, episode_seed)
            ret = float(np.mean([e["return"] for e in episodes]))
            steps += sum(e["steps"] for e in episodes)
            history.append({"waypoint": w, "mean_return": ret})
            losses.append(-ret)
        es.tell(xs, losses)
    best = max(history, key=lambda h: h["mean_return"])
    return {"waypoint": best["waypoint"], "train_mean_return": best["mean_return"], "history": history,
            "env_steps": steps, "evaluations": len(history), "generations": int(generations),
            "popsize": int(popsize)}
