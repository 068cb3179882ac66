"""What every claim evaluator shares (``reports.claims``): the verdict record, the claim record, the
margin helpers and the measurements drawn from a pool of tests (collapses, curves, shear-wetting
episodes). Definitions of each margin: docs/reports.md, "The statistic of each claim".
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from .records import Test, same_value

HOLDS, FAILS, NOT_RUN = "holds", "does not hold", "not run"


@dataclass(frozen=True)
class Claim:
    id: str
    source: str
    text: str
    evaluator: str
    figures: tuple[str, ...]
    params: dict
    note: str = ""         # what was measured where the claim fails for a reason the model explains


@dataclass(frozen=True)
class Verdict:
    verdict: str
    quantity: str
    values: str
    margin: float = math.nan   # > 0 exactly when the criterion holds (NaN when not run)

    @staticmethod
    def of(ok: bool, quantity: str, values: str, margin: float) -> Verdict:
        ok, margin = bool(ok), float(margin)
        if not math.isfinite(margin):       # undefined (NaN data): a full unit on the verdict's side
            margin = 1.0 if ok else -1.0
        elif (margin > 0) != ok:
            if abs(margin) > 1e-9:
                raise ValueError(f"{quantity}: margin {margin!r} disagrees with the verdict ({ok}): a bug in the "
                                 "evaluator's margin")
            margin = 1e-12 if ok else -1e-12    # a tie at the threshold: the verdict's side
        return Verdict(HOLDS if ok else FAILS, quantity, values, margin)



# -- shared measurements ------------------------------------------------------------------------------------

def _not_run(quantity: str, why: str) -> Verdict:
    return Verdict(NOT_RUN, quantity, why)


def _increasing(v, rtol: float = 1e-6) -> bool:
    v = np.asarray(v, float)
    return v.size >= 2 and bool(np.all(np.diff(v) > rtol * np.max(np.abs(v))))


def _increasing_margin(v, rtol: float = 1e-6) -> float:
    """Margin of :func:`_increasing`: the smallest step relative to the largest |value|, minus ``rtol``."""
    v = np.asarray(v, float)
    scale = float(np.max(np.abs(v))) if v.size else 0.0
    if v.size < 2 or not scale > 0:
        return -1.0
    return float(np.min(np.diff(v)) / scale - rtol)


def _share_margin(d, min_fraction: float, scale: float) -> float:
    """Margin of "``d > 0`` on at least ``min_fraction`` of the entries": the ``j``-th smallest entry
    over ``scale``, ``j`` the number of entries allowed to fail (> 0 exactly when the share holds)."""
    d = np.sort(np.asarray(d, float))
    if d.size == 0 or not scale > 0:
        return -1.0
    j = min(int(math.floor((1.0 - min_fraction) * d.size + 1e-9)), d.size - 1)
    return float(d[j] / scale)


def _g(x: float) -> str:
    return f"{x:.4g}"


def _bond(t: Test) -> str:
    return f"{t.initial_bond:g} {t.bond_unit}"


def _settled(t: Test) -> bool:
    """Compression curves of DEM tests go through their settled states (the records that close a
    stage); a lab CSV's rows are states already."""
    return t.origin == "DEM"


def _iso(pool, wet: bool) -> list[Test]:
    return [t for t in pool if t.path == "isotropic" and t.wets == wet]


def _curves(pool, control: str | None = None) -> dict[float, tuple[np.ndarray, np.ndarray, Test]]:
    """Isotropic compression curves without wetting, the longest one per initial bond.

    Tests of one bond that each give a single settled state (a constant-rate ramp to p, whose moving
    end is not a state, then a hold at p: the quick programme's saturated curve, one test per stress)
    are one curve through those states. With ``control``, only tests of that ``stage_control`` attr
    count, where the pool has any (the reference curve made under the control of the tests it is
    compared with)."""
    tests = _iso(pool, wet=False)
    if control is not None and any(_control(t) == control for t in tests):
        tests = [t for t in tests if _control(t) == control]
    out, single = {}, defaultdict(list)
    for t in tests:
        p, e = t.compression_curve(settled=_settled(t))
        if p.size == 1:
            single[t.initial_bond].append((p[0], e[0], t))
        if p.size >= 2 and (t.initial_bond not in out or p.size > out[t.initial_bond][0].size):
            out[t.initial_bond] = (p, e, t)
    for b, states in single.items():
        states.sort(key=lambda s: s[0])
        if len(states) >= 2 and (b not in out or len(states) > out[b][0].size):
            out[b] = (np.array([s[0] for s in states]), np.array([s[1] for s in states]), states[0][2])
    return dict(sorted(out.items()))


def _control(t: Test) -> str | None:
    """The stage control a DEM test ran under (attr ``stage_control``; None for lab data)."""
    return t.attrs.get("stage_control") if t.attrs else None


def _collapses(pool) -> dict[float, list[dict]]:
    """Isotropic wetting collapses grouped by initial bond, each group sorted by p. Two tests of one
    bond wetted at the same p (within 5 %; the curve BCDE and the wetting at 1 kPa of the same
    specimen) are one state of the collapse curve: their mean ``de``, the first test's other values."""
    out = defaultdict(list)
    for t in _iso(pool, wet=True):
        c = dict(t.collapse(), test=t)
        twin = next((o for o in out[t.initial_bond] if same_value(o["p"], c["p"])), None)
        if twin is None:
            out[t.initial_bond].append(dict(c, des=[c["de"]]))
        else:
            twin["des"].append(c["de"])
            twin["de"] = float(np.mean(twin["des"]))
    return {b: sorted(v, key=lambda c: c["p"]) for b, v in sorted(out.items())}


def _shear_wets(pool, paths=None) -> list[dict]:
    """Collapses during shear: the first wetting episode that comes after shear records."""
    out = []
    for t in pool:
        if not (t.shears and t.wets) or (paths and t.path not in paths):
            continue
        first_shear = int(np.argmax(t.stage_mask("shear")))
        for k, (a, _) in enumerate(t.episodes()):
            if a >= first_shear:
                out.append(dict(t.collapse(k), test=t, k=k))
                break
    return out


def yield_stress(p, e, drop_fraction: float) -> float:
    """Yield stress of a compression curve (seed Fig 6a): the first p at which e has fallen by
    ``drop_fraction`` of its total fall over the curve, interpolated in ln p."""
    o = np.argsort(p)
    p, e = np.asarray(p)[o], np.asarray(e)[o]
    target = e[0] - drop_fraction * (e[0] - e[-1])
    k = int(np.argmax(e <= target))
    if k == 0:
        return float(p[0])
    w = (e[k - 1] - target) / (e[k - 1] - e[k])
    return float(np.exp(np.log(p[k - 1]) + w * (np.log(p[k]) - np.log(p[k - 1]))))


def _tv(m1, m2) -> float:
    """Total variation distance between two contact-normal histograms normalised to unit sum."""
    return 0.5 * float(np.sum(np.abs(m1 / m1.sum() - m2 / m2.sum())))


