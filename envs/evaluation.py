"""Held-out evaluation of policies on ``dem_lab/WettingPath-v0``: episodes, means with intervals, a table.

A policy is given as ``act_for(episode_seed) -> (obs -> action)``. :func:`run_episodes` plays one
episode per specimen seed, reset with ``seed = episode_seed + k`` and ``options={"specimen_seed":
s}`` (the env's generator only draws the specimen, so a deterministic policy's episode depends on
the specimen alone); :func:`summarise` gives the mean return and collapse strain with 95 %
Student-t intervals over the specimens, the success rate and how the episodes ended;
:func:`markdown_table` the table of docs/envs.md.
"""

from __future__ import annotations

import math

import numpy as np

from ..reports.ensemble import t_interval


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0-7"``, ``"8,9,12-15"`` -> sorted distinct specimen seeds; refuses empty, negative and reversed ranges."""
    seeds: set[int] = set()
    for part in str(text).split(","):
        part = part.strip()
        lo, sep, hi = part.partition("-")
        try:
            a, b = (int(lo), int(hi)) if sep else (int(part), int(part))
        except ValueError:
            raise ValueError(f"seed set {text!r}: {part!r} is not an integer or a range a-b of integers >= 0") from None
        if a < 0 or b < a:
            raise ValueError(f"seed set {text!r}: range {part!r} must be a-b with 0 <= a <= b")
        seeds.update(range(a, b + 1))
    return tuple(sorted(seeds))


def disjoint_seed_sets(train: str, held_out: str) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Training and held-out specimen seeds; a seed in both is a ``ValueError`` naming it."""
    tr, ev = parse_seeds(train), parse_seeds(held_out)
    common = sorted(set(tr) & set(ev))
    if common:
        raise ValueError(f"--train-seeds {train!r} and --eval-seeds {held_out!r} share specimen seeds {common}: "
                         "held-out specimens must not be trained on")
    return tr, ev


def episode_end(info: dict, truncated: bool) -> str:
    """How an episode ended: ``cell error``, the failure's name, ``success``, ``truncated`` or ``ended``."""
    if "error" in info:
        return "cell error"
    if info.get("failure"):
        return info["failure"]
    if info.get("is_success"):
        return "success"
    return "truncated" if truncated else "ended"


def run_episodes(env, act_for, specimen_seeds, episode_seed: int) -> list[dict]:
    """One episode per specimen seed; ``act_for(episode_seed) -> (obs -> action)``. Each row: the
    specimen and episode seeds, return, env steps, DEM steps, collapse strain, success and end."""
    out = []
    for k, spec in enumerate(specimen_seeds):
        seed = episode_seed + k
        act = act_for(seed)
        obs, info = env.reset(seed=seed, options={"specimen_seed": int(spec)})
        total, steps, dem, done, truncated = 0.0, 0, 0, False, False
        while not done:
            obs, r, terminated, truncated, info = env.step(act(obs))
            total += float(r)
            steps += 1
            dem += int(info.get("dem_steps", 0))
            done = terminated or truncated
        out.append({"specimen_seed": int(spec), "episode_seed": seed, "return": total, "steps": steps,
                    "dem_steps": dem,
                    "collapse_strain": float(info["collapse_strain"]), "success": bool(info["is_success"]),
                    "end": episode_end(info, truncated)})
    return out


def interval(values) -> dict:
    """Mean and 95 % Student-t interval (``dem_lab.reports.ensemble.t_interval``); NaN bounds below 2 values."""
    v = np.asarray(values, float)
    if v.size < 2:
        m = float(v.mean()) if v.size else math.nan
        return {"mean": m, "low": math.nan, "high": math.nan}
    m, lo, hi = t_interval(v)
    return {"mean": m, "low": lo, "high": hi}


def summarise(episodes: list[dict]) -> dict:
    """Mean return and collapse strain with intervals (:func:`interval`), success rate, episode ends."""
    ends: dict[str, int] = {}
    for e in episodes:
        ends[e["end"]] = ends.get(e["end"], 0) + 1
    return {"return": interval([e["return"] for e in episodes]),
            "collapse_strain": interval([e["collapse_strain"] for e in episodes]),
            "success": float(np.mean([e["success"] for e in episodes])), "ends": ends, "episodes": episodes}


def finite_or_none(x):
    """``x`` with every NaN or infinity replaced by None (strict JSON)."""
    if isinstance(x, dict):
        return {k: finite_or_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite_or_none(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def markdown_table(results: dict, n_specimens: int) -> str:
    """The table of :func:`summarise` results ``{policy name: summary}``, one row per policy."""
    def cell(s, fmt):
        lo, hi = s["low"], s["high"]
        return f"{s['mean']:{fmt}} [{lo:{fmt}}, {hi:{fmt}}]"

    lines = [f"| policy | return, mean [95 % CI] | collapse strain, mean [95 % CI] | success | episode ends "
             f"({n_specimens} held-out specimens) |", "|---|---|---|---|---|"]
    for name, r in results.items():
        ends = ", ".join(f"{k} ({v})" for k, v in sorted(r["ends"].items(), key=lambda kv: -kv[1]))
        lines.append(f"| {name} | {cell(r['return'], '.3f')} | {cell(r['collapse_strain'], '.4f')} | "
                     f"{r['success']:.0%} | {ends} |")
    return "\n".join(lines)
