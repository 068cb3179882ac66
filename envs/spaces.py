"""Action and observation spaces of the wetting-path environment, and the maps to and from the cell.

Action: ``Box(-1, 1, (3,), float32)`` scaled by the per-step maxima of the config:

* ``action_mode="sigma"``: ``(d sigma1, d sigma3, d s) = a * (max_dsigma, max_dsigma, max_dsuction)``;
* ``action_mode="pq"``: ``(d p, d q, d s)`` likewise, with ``p = (sigma1 + sigma3) / 2`` and
  ``q = sigma1 - sigma3`` (2D biaxial convention, docs/physics.md).

The increments add to the net stresses the cell currently holds (``TriaxialCell.target``, kPa)
and to the current suction (kPa). Commanded stresses are kept in ``[stress_min, stress_max]``
and suction in ``[0, suction_max]``; a suction below ``suction_zero_tol`` becomes 0 (full wetting).
Out-of-space actions are clipped (never wrapped); NaN components count as 0 and +-inf as +-1.
Boolean, complex, string and object actions are refused (``ValueError``).

Observation: ``Box(low, high, float32)`` laid out by :func:`observation_fields`; every value is
clipped into its bounds and a non-finite value is replaced by 0 (clipped into bounds).
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces

STRESS_OBS_MAX = 5000.0   # kPa, upper bound of observed net stresses
SUCTION_OBS_MAX = 1e4     # kPa
P_S_OBS_MAX = 500.0       # N


def observation_fields(n_bins: int) -> list[tuple[str, str, float, float]]:
    """``(name, units, low, high)`` of every observation component, in order."""
    fields = [
        ("eps1", "1", -0.5, 0.5),            # axial strain, compression positive
        ("eps3", "1", -0.5, 0.5),            # lateral strain
        ("epsv", "1", -1.0, 1.0),            # eps1 + eps3
        ("e", "1", 0.0, 2.0),                # 2D void ratio
        ("sigma1", "kPa", 0.0, STRESS_OBS_MAX),  # measured axial net stress (wall forces)
        ("sigma3", "kPa", 0.0, STRESS_OBS_MAX),  # measured lateral net stress
        ("sigma1_target", "kPa", 0.0, STRESS_OBS_MAX),  # commanded axial net stress (the actions move it)
        ("sigma3_target", "kPa", 0.0, STRESS_OBS_MAX),  # commanded lateral net stress
        ("suction", "kPa", 0.0, SUCTION_OBS_MAX),
        ("P_s", "N", 0.0, P_S_OBS_MAX),      # adhesive force per contact (seed Eq. 4-5)
    ]
    width = 180.0 / n_bins
    fields += [(f"normals_{k * width:g}_{(k + 1) * width:g}deg", "1", 0.0, 1.0) for k in range(n_bins)]
    fields += [
        ("fabric_anisotropy", "1", 0.0, 2.0),  # 2 (l1 - l2) / (l1 + l2) of the fabric tensor
        ("coordination", "1", 0.0, 12.0),      # particle-particle contacts per disc
        ("goal_sigma1", "kPa", 0.0, STRESS_OBS_MAX),
        ("goal_sigma3", "kPa", 0.0, STRESS_OBS_MAX),
        ("goal_e", "1", 0.0, 2.0),             # 0 when the task has no void ratio goal
    ]
    return fields


def observation_space(n_bins: int) -> spaces.Box:
    f = observation_fields(n_bins)
    low = np.array([x[2] for x in f], dtype=np.float32)
    high = np.array([x[3] for x in f], dtype=np.float32)
    return spaces.Box(low, high, dtype=np.float32)


def action_space() -> spaces.Box:
    return spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)


def make_observation(record: dict, target: dict, goal: tuple, space: spaces.Box):
    """The observation vector of a cell record (docs/results.md names) and the commanded stresses
    ``target`` (``TriaxialCell.target``, kPa); returns ``(obs, replaced)``.

    ``replaced`` lists the components that were NaN or infinite (replaced by 0, then clipped).
    """
    hist = np.asarray(record["contact_normals"], dtype=float)
    total = hist.sum()
    hist = hist / total if total > 0 else np.zeros_like(hist)
    values = [record["eps1"], record["eps3"], record["epsv"], record["e"], record["sigma1"], record["sigma3"],
              target["sigma1"], target["sigma3"], record["suction"], record["P_s"], *hist,
              record["fabric_anisotropy"], record["coordination"],
              goal[0], goal[1], 0.0 if math.isnan(goal[2]) else goal[2]]
    raw = np.array(values, dtype=np.float64)
    bad = ~np.isfinite(raw)
    replaced = []
    if bad.any():
        names = [f[0] for f in observation_fields(hist.size)]
        replaced = [names[k] for k in np.flatnonzero(bad)]
        raw[bad] = 0.0
    obs = np.clip(raw, space.low, space.high).astype(np.float32)
    return obs, replaced


def check_action_type(action) -> np.ndarray:
    """The action as an array of real numbers (float or integer dtype); a boolean, complex, string or
    object action is a ``ValueError`` (NumPy would turn ``True`` into 1, drop an imaginary part, parse
    ``"0.5"``)."""
    a = np.asarray(action)
    if a.dtype.kind not in "fiu":
        raise ValueError(f"action {action!r}: must be real numbers (float or integer), not dtype {a.dtype}")
    return a


def clip_action(action) -> tuple[np.ndarray, bool]:
    """``(a, clipped)``: the action as float64 in [-1, 1]^3; ``clipped`` if anything was changed."""
    a = check_action_type(action).astype(np.float64)
    if a.shape != (3,):
        raise ValueError(f"action shape {a.shape}: must be (3,)")
    nan = ~np.isfinite(a)
    a = np.where(nan, np.where(np.isposinf(a), 1.0, np.where(np.isneginf(a), -1.0, 0.0)), a)
    clipped = bool(nan.any() or (np.abs(a) > 1.0).any())
    return np.clip(a, -1.0, 1.0), clipped


def command(a: np.ndarray, config, sigma1: float, sigma3: float, suction: float) -> tuple[float, float, float, bool]:
    """New commanded ``(sigma1, sigma3, suction)`` (kPa) from a clipped action; flag if stresses were limited."""
    d0, d1 = a[0] * config.max_dsigma, a[1] * config.max_dsigma
    if config.action_mode == "pq":
        p, q = 0.5 * (sigma1 + sigma3) + d0, (sigma1 - sigma3) + d1
        s1, s3 = p + 0.5 * q, p - 0.5 * q
    else:
        s1, s3 = sigma1 + d0, sigma3 + d1
    c1 = min(max(s1, config.stress_min), config.stress_max)
    c3 = min(max(s3, config.stress_min), config.stress_max)
    s = min(max(suction + a[2] * config.max_dsuction, 0.0), config.suction_max)
    if s < config.suction_zero_tol:
        s = 0.0
    return float(c1), float(c3), float(s), bool(c1 != s1 or c3 != s3)
