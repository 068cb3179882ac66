"""The claims table: each qualitative statement of the seed paper (``claims.toml``) measured on results.

Every evaluator takes the tests that feed the claim's figures and returns a :class:`Verdict`: the
quantity measured, its values, and "holds", "does not hold" or "not run" (inputs missing), plus the
claim's *margin*: a signed number that is > 0 exactly when the claim's criterion holds (its
definition is in each evaluator's docstring and in docs/reports.md). The same evaluators score DEM
results and laboratory CSV data (bond = ``P_s`` [N] or suction ``s`` [kPa]). Claims are written once in
``claims.toml``; tolerances are documented there.

Replicates (``docs/programmes.md``): :func:`evaluate_ensemble` runs every evaluator on each replicate's
tests (replicate ``r`` of every test, made on the same specimen) and scores the margins over the
replicates (``reports.ensemble``).
"""

from __future__ import annotations

import math
import tomllib
from collections import defaultdict
from dataclasses import dataclass
from importlib import resources

import numpy as np

from dem_lab.bonding import bonding_stress as eq4_bonding_stress

from .records import Test, interp_log, same_value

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


def load_claims(text: str | None = None) -> list[Claim]:
    """The claims of ``reports/claims.toml`` (or of ``text``) in file order."""
    if text is None:
        text = resources.files(__package__).joinpath("claims.toml").read_text()
    rows = tomllib.loads(text)["claim"]
    return [Claim(r["id"], r["source"], r["text"], r["evaluator"], tuple(r.get("figures", ["*"])),
                  dict(r.get("params", {})), r.get("note", "")) for r in rows]


def evaluate(claims: list[Claim], tests: list[Test]) -> dict[str, Verdict]:
    """Evaluate every claim on ``tests``; ``all_of`` claims combine the verdicts of others."""
    out: dict[str, Verdict] = {}
    for c in claims:
        if c.evaluator != "all_of":
            pool = [t for t in tests if "*" in c.figures or t.feeds(c.figures)]
            out[c.id] = EVALUATORS[c.evaluator](pool, **c.params)
    for c in claims:
        if c.evaluator == "all_of":
            out[c.id] = all_of(out, **c.params)
    return out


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


# -- evaluators: section 4.2 (isotropic compression, Figs 6-7) -------------------------------------

def converge_high_p(pool, ratio: float) -> Verdict:
    """Fig 6a: spread of e between curves at the highest common p against the largest spread.
    Margin: ``ratio - spread(p_max) / largest spread``."""
    q = "spread of e between compression curves (max - min over P_s)"
    cur = _curves(pool)
    if len(cur) < 2:
        return _not_run(q, "needs isotropic compression curves for at least two initial bonds")
    lo = max(np.log(c[0].min()) for c in cur.values())
    hi = min(np.log(c[0].max()) for c in cur.values())
    if hi <= lo:
        return _not_run(q, "compression curves share no range of p")
    grid = np.exp(np.linspace(lo, hi, 60))
    ee = np.array([interp_log(grid, p, e) for p, e, _ in cur.values()])
    spread = ee.max(0) - ee.min(0)
    k = int(np.argmax(spread))
    ok = spread[k] > 0 and spread[-1] <= ratio * spread[k]
    margin = ratio - spread[-1] / spread[k] if spread[k] > 0 else -1.0
    return Verdict.of(ok, q, f"{_g(spread[-1])} at p = {_g(grid[-1])} kPa; largest {_g(spread[k])} "
                             f"at p = {_g(grid[k])} kPa (limit ratio {ratio})", margin)


def yield_stress_increases(pool, drop_fraction: float) -> Verdict:
    """Fig 6a: yield stress p_y of each compression curve, increasing with the initial bond.
    Margin: smallest step of p_y between bonds / largest p_y."""
    q = f"yield stress p_y [kPa] ({drop_fraction:.0%} of the fall of e)"
    cur = _curves(pool)
    if len(cur) < 2 or max(cur) <= 0:
        return _not_run(q, "needs compression curves for two bonds, one of them > 0")
    py = {b: yield_stress(p, e, drop_fraction) for b, (p, e, _) in cur.items()}
    unit = next(iter(cur.values()))[2].bond_unit
    return Verdict.of(_increasing(list(py.values())), q, ", ".join(f"{b:g} {unit}: {_g(v)}" for b, v in py.items()),
                      _increasing_margin(list(py.values())))


def collapse_increases_with_bond(pool, min_collapse_fraction: float = 0.0, p_kPa: float | None = None) -> Verdict:
    """Fig 6b: collapse de at the same wetting p, increasing with the initial bond. Stresses where every
    collapse is below ``min_collapse_fraction`` of the largest are too small to judge and skipped.
    With ``p_kPa`` only the wetting stress within 5 % of it is judged (the seed's example: FD > F'D at
    98 kPa). Margin: the smallest step of de between bonds (over the judged stresses) / largest de there."""
    q = "collapse de at the same mean stress" + (f" (p = {p_kPa:g} kPa)" if p_kPa is not None else "")
    groups: list[list[dict]] = []
    for c in (c for cs in _collapses(pool).values() for c in cs):
        g = next((g for g in groups if same_value(g[0]["p"], c["p"])), None)
        (g.append(c) if g is not None else groups.append([c]))
    groups = [sorted(g, key=lambda c: c["test"].initial_bond) for g in groups
              if len({c["test"].initial_bond for c in g}) >= 2
              and (p_kPa is None or same_value(g[0]["p"], p_kPa))]
    if not groups:
        return _not_run(q, "needs isotropic wetting at one p from at least two initial bonds"
                        + (f", at {p_kPa:g} kPa" if p_kPa is not None else ""))
    big = max(abs(c["de"]) for g in groups for c in g)
    judged = [g for g in groups if big > 0 and max(abs(c["de"]) for c in g) >= min_collapse_fraction * big]
    ok = bool(judged) and all(_increasing([c["de"] for c in g]) for g in judged)
    margin = min((_increasing_margin([c["de"] for c in g]) for g in judged), default=-1.0)
    vals = "; ".join(f"p = {_g(g[0]['p'])} kPa: " + ", ".join(f"{_bond(c['test'])} -> {_g(c['de'])}" for c in g)
                     + ("" if g in judged else " (too small, skipped)") for g in groups)
    return Verdict.of(ok, q, vals, margin)


def collapse_depends_on_p(pool, min_rel_range: float) -> Verdict:
    """Fig 3 / 6b: relative range of collapse over the wetting stresses of one initial bond.
    Margin: smallest relative range minus ``min_rel_range``."""
    q = "(max de - min de) / max de over wetting p"
    groups = {b: cs for b, cs in _collapses(pool).items() if len({round(np.log(c['p']), 2) for c in cs}) >= 2}
    if not groups:
        return _not_run(q, "needs isotropic wetting at two or more p from one initial bond")
    rel = {b: (max(c["de"] for c in cs) - min(c["de"] for c in cs)) / max(abs(max(c["de"] for c in cs)), 1e-300)
           for b, cs in groups.items()}
    unit = next(iter(groups.values()))[0]["test"].bond_unit
    return Verdict.of(all(r >= min_rel_range for r in rel.values()), q,
                      ", ".join(f"{b:g} {unit}: {_g(r)}" for b, r in rel.items()) + f" (needs >= {min_rel_range})",
                      min(rel.values()) - min_rel_range)


def interior_maximum(pool, min_rise: float) -> Verdict:
    """Fig 6b, Conclusion (1): de(p) of one initial bond peaks strictly inside the range of p.
    Margin (smallest over bonds): ``(max interior de - max end de) / max de - min_rise``."""
    q = "collapse de against wetting p"
    groups = {b: cs for b, cs in _collapses(pool).items() if len(cs) >= 3}
    if not groups:
        return _not_run(q, "needs isotropic wetting at three or more p from one initial bond")
    oks, vals, margins = [], [], []
    for cs in groups.values():
        de = np.array([c["de"] for c in cs])
        k = int(np.argmax(de))
        oks.append(0 < k < de.size - 1 and de[k] - max(de[0], de[-1]) >= min_rise * de[k] > 0)
        margins.append(_interior_margin(de) - min_rise if de[k] > 0 else -1.0)
        vals.append(f"{_bond(cs[0]['test'])}: " + ", ".join(f"{_g(c['de'])} @ {_g(c['p'])} kPa" for c in cs))
    return Verdict.of(all(oks), q, "; ".join(vals), min(margins))


def _interior_margin(de) -> float:
    """``(max interior value - max end value) / max value``: > 0 when the maximum is strictly inside."""
    de = np.asarray(de, float)
    top = float(np.max(de))
    return float((np.max(de[1:-1]) - max(de[0], de[-1])) / top) if top > 0 and de.size >= 3 else -1.0


def peak_stress(p, de) -> float:
    """Stress of the largest collapse between the wetting stresses: the vertex in ln p of the parabola
    through the largest ``de`` and its two neighbours (at an end of the range: that end), so the peak
    is located between the stresses of the grid rather than snapped to one of them."""
    lp, de = np.log(np.asarray(p, float)), np.asarray(de, float)
    k = int(np.argmax(de))
    if k == 0 or k == de.size - 1:
        return float(np.exp(lp[k]))
    a, b, _ = np.polyfit(lp[k - 1:k + 2], de[k - 1:k + 2], 2)
    x = -b / (2 * a) if a < 0 else lp[k]
    return float(np.exp(np.clip(x, lp[k - 1], lp[k + 1])))


def max_near_yield(pool, factor: float, drop_fraction: float) -> Verdict:
    """Fig 6a-b: collapse rises to a peak inside the range of p (it increases below and decreases above)
    at a stress (:func:`peak_stress`) within a factor of the yield stress of the same bond. Margin
    (smallest over bonds): the smaller of the interior-maximum margin (``interior_maximum`` with no
    rise) and ``1 - |ln(p_peak / p_y)| / ln(factor)``."""
    q = "p at maximum collapse / yield stress p_y"
    cur, col = _curves(pool), _collapses(pool)
    both = [b for b in col if b in cur and b > 0 and len(col[b]) >= 3]
    if not both:
        return _not_run(q, "needs a compression curve and wetting at three or more p for the same bond")
    vals, margins = [], []
    for b in both:
        pk = peak_stress([c["p"] for c in col[b]], [c["de"] for c in col[b]])
        py = yield_stress(cur[b][0], cur[b][1], drop_fraction)
        near = 1.0 - abs(math.log(pk / py)) / math.log(factor)
        margins.append(min(_interior_margin([c["de"] for c in col[b]]), near))
        vals.append(f"{_bond(cur[b][2])}: p_peak = {_g(pk)} kPa, p_y = {_g(py)} kPa, ratio {_g(pk / py)}")
    return Verdict.of(min(margins) > 0, q, "; ".join(vals) + f" (within x{factor:g})", min(margins))


def near_reference_curve(pool, reference: str, points: str, scale: str, tol: float) -> Verdict:
    """Fig 3 / 6b: distance in e of post-collapse states from a reference compression curve.

    ``reference``: ``saturated`` (isotropic, bond 0, no wetting) or ``post_wet`` (the widest curve
    compressed after wetting). ``points``: ``end_of_wet`` (state at the end of each wetting),
    ``post_wet`` (that and the compression after it) or ``post_wet_curves`` (only tests compressed after
    wetting). ``scale``: ``collapse`` (the collapse de of the test each state belongs to: the offset over
    the collapse at each stress) or ``reference_range`` (e range of the reference). The statistic is
    ``sum |e - e_ref(p)| / sum scale`` over the states: the mean offset in units of the collapse, which
    one state near a jagged stretch of the reference moves little (the largest offset did).
    Margin: ``(tol - statistic) / max(tol, statistic)``: ``1 - statistic / tol`` below the bar, ``tol /
    statistic - 1`` above it (at least -1), so that a specimen whose scale is nearly 0 (a saturated
    curve that barely moves) counts as one clear miss rather than outweighing the other specimens.
    """
    q = f"mean |e - e_ref(p)| / {scale} (reference: {reference})"
    wet = _iso(pool, wet=True)
    if reference == "saturated":
        controls = [_control(t) for t in wet]     # the reference is loaded as most wetting tests are
        control = max(sorted(set(controls), key=str), key=controls.count) if controls else None
        sat = {b: c for b, c in _curves(pool, control).items() if b == 0} or \
            {b: c for b, c in _curves(pool).items() if b == 0}
        if not sat:
            return _not_run(q, "needs an isotropic compression curve with bond 0 and no wetting")
        p_ref, e_ref, ref_t = sat[0]
    else:
        post = [(t, *t.compression_curve(after_wet=True, settled=_settled(t))) for t in wet]
        post = [x for x in post if x[1].size >= 2]
        if not post:
            return _not_run(q, "needs a test compressed after wetting")
        ref_t, p_ref, e_ref = max(post, key=lambda x: np.ptp(np.log(x[1])))
    dev, scl = [], []      # |e - e_ref| of every state, and the scale of the test it belongs to
    for t in wet:
        if t is ref_t:
            continue
        if points == "end_of_wet":
            c = t.collapse(len(t.episodes()) - 1)
            p, e = np.array([t.rec["p"][c["end"]]]), np.array([c["e_after"]])
        else:
            p, e = t.compression_curve(after_wet=True, settled=_settled(t))
            if points == "post_wet_curves" and p.size < 2:
                continue
        d = np.abs(e - interp_log(p, p_ref, e_ref))
        d = d[np.isfinite(d)]
        dev.extend(d)
        scl.extend([t.collapse()["de"] if scale == "collapse" else float(np.ptp(e_ref))] * d.size)
    if not dev:
        return _not_run(q, "no post-collapse state within the p range of the reference curve")
    s = float(np.sum(scl))
    r = float(np.sum(dev)) / s if s > 0 else np.inf
    return Verdict.of(r <= tol, q, f"mean deviation {_g(np.mean(dev))} = {_g(r)} x {scale} "
                                   f"(mean {_g(np.mean(scl))}), {len(dev)} states (limit {tol})",
                      (tol - r) / max(tol, r) if np.isfinite(r) else -1.0)


def release_rate(pool, min_collapse_fraction: float) -> Verdict:
    """Fig 7: collapse over the first half of the bond release against the second half.
    Margin: ``sum (second half - first half) / sum de`` over the judged curves (every wetting stress
    of Fig 7 at once: the pooled share of the collapse that comes late; the smallest share over the
    curves, which the worst curve's record noise decided, was the margin before)."""
    q = "de over first / second half of the release"
    curves = []
    for t in _iso(pool, wet=True):
        c = t.collapse()
        a, b = c["start"], c["end"]
        b0 = t.bond[a]
        released, e = b0 - t.bond[a:b + 1], t.rec["e"][a:b + 1]
        if not b0 > 0 or released.max() < b0 * (1 - 1e-6):
            continue
        e_half = np.interp(b0 / 2, np.maximum.accumulate(released), e)
        curves.append((c["p"], e[0] - e_half, e_half - e[-1], c["de"], t))
    if not curves:
        return _not_run(q, "needs isotropic wetting records with the bond released to zero")
    big = max(abs(c[3]) for c in curves)
    judged = [c for c in curves if abs(c[3]) >= min_collapse_fraction * big and big > 0]
    if not judged:
        return _not_run(q, "no wetting produced measurable collapse")
    vals = ", ".join(f"p = {_g(c[0])} kPa: {_g(c[1])} / {_g(c[2])}" + ("" if c in judged else " (too small, skipped)")
                     for c in sorted(curves, key=lambda c: c[0]))
    effect = sum(c[2] - c[1] for c in judged) / sum(abs(c[3]) for c in judged)
    return Verdict.of(effect > 0, q, vals + f"; pooled (second - first) / de = {_g(effect)}", effect)


def bonding_stress(pool, expected: dict, tol: float) -> Verdict:
    """Sec. 4.2, Eq. 4: 2D mean-field bonding stress Z P_s / (2 pi R_m t (1 + e)) of each DEM test, with
    Z and e at the first loaded equilibrium record (end of stage, p > 0, Z > 0; else the first loaded
    record), R_m the ``R_m`` attr (else the mean radius) and t the ``material_thickness`` attr.
    Margin: ``tol - max |sigma_s / expected - 1|``."""
    q = "sigma_s [kPa]: 2D mean-field (Eq. 4 with R_m), Z at first loaded equilibrium"
    rows = {}
    for t in pool:
        key = f"{t.initial_bond:g}"
        ds = t.ds
        if (key not in expected or ds is None or "radius" not in ds or "coordination" not in ds
                or "material_thickness" not in t.attrs):
            continue
        zz = ds["coordination"].values.astype(float)
        loaded = (t.rec["p"] > 0) & (zz > 0)
        if not loaded.any():
            continue
        settled = loaded & (t.rec["end_of_stage"] == 1) & ~t.moving_ends()
        i = int(np.argmax(settled)) if settled.any() else int(np.argmax(loaded))
        z, e = float(zz[i]), float(t.rec["e"][i])
        rm = float(t.attrs["R_m"]) if "R_m" in t.attrs else float(np.mean(ds["radius"].values))
        th = float(t.attrs["material_thickness"])
        s2d = z * t.initial_bond / (2 * np.pi * rm * th * (1 + e)) / 1e3
        eq4 = eq4_bonding_stress(t.initial_bond, rm, e)
        rows.setdefault(key, (s2d, eq4, expected[key]))
    if not rows:
        return _not_run(q, "needs DEM result files with P_s in " + ", ".join(expected) + " N and radius, thickness")
    ok = all(abs(s / x - 1) <= tol for s, _, x in rows.values())
    return Verdict.of(ok, q, "; ".join(f"{k} N: {_g(s)} (Eq. 4: {_g(e4)}), paper {x:g}"
                                       for k, (s, e4, x) in sorted(rows.items(), key=lambda r: float(r[0]))),
                      tol - max(abs(s / x - 1) for s, _, x in rows.values()))


# -- evaluators: section 4.3 (shear, Figs 8-10) -----------------------------------------------------

def _shear_plain(pool, paths=None) -> dict[str, dict[float, Test]]:
    out = defaultdict(dict)
    for t in pool:
        if t.shears and not t.wets and (not paths or t.path in paths):
            out[t.path].setdefault(t.initial_bond, t)
    return {k: dict(sorted(v.items())) for k, v in out.items()}


def _shear_window(lo: dict, hi: dict, n: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """Common axial-strain grid of two shear curves, from 5 % of the shorter one's strain to its end,
    and the stress-ratio difference ``hi - lo`` on it (records interpolated)."""
    top = min(np.nanmax(lo["eps1"]), np.nanmax(hi["eps1"]))
    grid = np.linspace(0.05 * top, top, n)
    return grid, np.interp(grid, hi["eps1"], hi["stress_ratio"]) - np.interp(grid, lo["eps1"], lo["stress_ratio"])


def shear_stronger_with_bond(pool) -> Verdict:
    """Fig 8: stress ratio of the largest bond against that of the smallest at the same axial strain,
    per path (strains from the start of shear). The effect is the mean stress-ratio difference over the
    common strain window (5 % of it to its end: the whole curve the figure shows), over the low bond's
    peak ratio; averaging over the window makes it robust to the record-to-record jaggedness of both
    curves. Margin: the smallest effect over the paths (the claim is made on each path)."""
    q = "mean stress ratio(high bond) - stress ratio(low bond) over eps1 / peak ratio(low bond)"
    groups = {k: v for k, v in _shear_plain(pool).items() if len(v) >= 2}
    if not groups:
        return _not_run(q, "needs un-wetted shear tests with two initial bonds on one path")
    vals, margins = [], []
    for path, by in groups.items():
        lo, hi = by[min(by)].shear_curve(), by[max(by)].shear_curve()
        _, d = _shear_window(lo, hi)
        margins.append(float(np.mean(d)) / float(np.nanmax(lo["stress_ratio"])) if d.size else -1.0)
        vals.append(f"{path}: mean diff {_g(d.mean())}, above on {np.mean(d > 0):.0%} of eps1 "
                    f"({_bond(by[max(by)])} vs {_bond(by[min(by)])})")
    return Verdict.of(min(margins) > 0, q, "; ".join(vals), min(margins))


def shear_strength(t: Test) -> float:
    """Peak of the shear states (records averaged over :data:`~reports.records.SHEAR_WINDOW` of axial
    strain, as Figs 4 and 8 plot them): the peak of the curve, not of one jagged record."""
    _, st = t.shear_states()
    return float(np.nanmax(st["stress_ratio"]))


def peak_strength_increases(pool, paths=None) -> Verdict:
    """Fig 4 / 8: peak stress ratio sigma1/sigma3 of un-wetted shear tests (:func:`shear_strength`),
    increasing with the bond. Margin: smallest step of the peak between bonds / largest peak."""
    q = "peak stress ratio sigma1/sigma3 (shear states)"
    groups = {k: v for k, v in _shear_plain(pool, paths).items() if len(v) >= 2}
    if not groups:
        return _not_run(q, "needs un-wetted shear tests with two initial bonds on one path")
    oks, vals, margins = [], [], []
    for path, by in groups.items():
        peak = [shear_strength(t) for t in by.values()]
        oks.append(_increasing(peak))
        margins.append(_increasing_margin(peak))
        vals.append(f"{path}: " + ", ".join(f"{_bond(t)} -> {_g(v)}" for t, v in zip(by.values(), peak, strict=True)))
    return Verdict.of(all(oks), q, "; ".join(vals), min(margins))


def _fitted_change(r, x) -> tuple[float, float]:
    """Least-squares line of ``x`` against the stress ratio ``r``: (its change over the range of ``r``,
    its value at the largest ``r``). A fit uses every ratio, so one noisy collapse moves it less than
    it moves a step between neighbours."""
    slope, icpt = np.polyfit(r, x, 1)
    return float(slope * np.ptp(r)), float(icpt + slope * np.max(r))


def collapse_strains_vs_ratio(pool, weak_tol: float, paths=None) -> Verdict:
    """Fig 5 / 9, Conclusion (2): collapse strains against the stress ratio wetted at, per path and bond.

    Each strain is fitted by a line in the stress ratio (:func:`_fitted_change`): ``c1``, ``c3``, ``cv``
    are the fitted changes of deps1, deps3, depsv over the ratios, ``rel(x) = |c_x| / mean |x|``.
    Margin: the smallest of ``c1 / max |deps1|`` (eps1 increases), ``-c3 / max |deps3|`` (eps3 goes to
    extension), ``-fit(deps3 at the largest ratio) / max |deps3|`` (it is in extension there),
    ``weak_tol - rel(epsv)`` and ``(rel(eps1) - rel(epsv)) / rel(eps1)`` (epsv depends weakly on it; at
    least -1, so that a specimen whose eps1 barely moves does not outweigh the others, its sign kept)."""
    q = "collapse deps1, deps3, depsv against stress ratio (line fits)"
    groups = defaultdict(list)
    for c in _shear_wets(pool, paths):
        groups[(c["test"].path, c["test"].initial_bond)].append(c)
    groups = {k: sorted(v, key=lambda c: c["ratio"]) for k, v in groups.items()
              if len({round(c["ratio"], 3) for c in v}) >= 2}
    if not groups:
        return _not_run(q, "needs wetting during shear at two or more stress ratios from one bond")
    vals, margins = [], []
    for (path, _), cs in sorted(groups.items()):
        r = np.array([c["ratio"] for c in cs])
        e1, e3, ev = (np.array([c[k] for c in cs]) for k in ("deps1", "deps3", "depsv"))
        (c1, _), (c3, end3), (cv, _) = (_fitted_change(r, x) for x in (e1, e3, ev))
        rel1, relv = abs(c1) / max(np.mean(np.abs(e1)), 1e-300), abs(cv) / max(np.mean(np.abs(ev)), 1e-300)
        s1, s3 = float(np.max(np.abs(e1))) or 1e-300, float(np.max(np.abs(e3))) or 1e-300
        parts = {"eps1 increases": c1 / s1, "eps3 extends": min(-c3 / s3, -end3 / s3),
                 "epsv weak": min(weak_tol - relv, max((rel1 - relv) / max(rel1, 1e-300), -1.0))}
        margins.append(min(parts.values()))
        vals.append(f"{path}, {_bond(cs[0]['test'])}: " + ", ".join(
            f"R={_g(c['ratio'])}: {_g(c['deps1'])}/{_g(c['deps3'])}/{_g(c['depsv'])}" for c in cs)
            + " [" + ", ".join(f"{k}: {'yes' if v > 0 else 'no'}" for k, v in parts.items()) + "]")
    return Verdict.of(min(margins) > 0, q, "; ".join(vals), min(margins))


def post_wet_follows_reference(pool, tol: float) -> Verdict:
    """Fig 9: after collapse, stress ratio against eps1 against that of the bond-0 specimen on the same path.
    Margin: ``tol - largest relative mean deviation``."""
    q = "mean |R - R_0| after collapse / (max R_0 - 1)"
    refs = {path: by[0] for path, by in _shear_plain(pool).items() if 0 in by}
    oks, vals, margins = [], [], []
    for c in _shear_wets(pool):
        t = c["test"]
        if t.path not in refs:
            continue
        ref, cur = refs[t.path].shear_curve(), t.shear_curve()
        after = cur["index"] > c["end"]
        x = cur["eps1"][after]
        x_ok = x <= np.nanmax(ref["eps1"])
        if x_ok.sum() < 2:
            continue
        d = np.mean(np.abs(cur["stress_ratio"][after][x_ok] - np.interp(x[x_ok], ref["eps1"], ref["stress_ratio"])))
        r = d / (np.nanmax(ref["stress_ratio"]) - 1)
        oks.append(r <= tol)
        margins.append(tol - r)
        vals.append(f"{t.test_id} ({t.path}, R={_g(c['ratio'])}): {_g(r)}")
    if not oks:
        return _not_run(q, "needs wetting during shear followed by shear, and a bond-0 shear test on the same path")
    return Verdict.of(all(oks), q, "; ".join(vals) + f" (limit {tol})", min(margins))


def epsv_collapse_increases_with_bond(pool) -> Verdict:
    """Fig 10: volumetric collapse strain during shear, increasing with the initial bond at one ratio.
    Margin: smallest step of depsv between bonds / largest |depsv|."""
    q = "collapse depsv during shear against initial bond"
    groups: list[list[dict]] = []
    for c in _shear_wets(pool):
        g = next((g for g in groups if g[0]["test"].path == c["test"].path and same_value(g[0]["ratio"], c["ratio"])),
                 None)
        (g.append(c) if g is not None else groups.append([c]))
    groups = [sorted(g, key=lambda c: c["test"].initial_bond) for g in groups
              if len({c["test"].initial_bond for c in g}) >= 2]
    if not groups:
        return _not_run(q, "needs wetting during shear at one stress ratio from two initial bonds")
    ok = all(_increasing([c["depsv"] for c in g]) for g in groups)
    return Verdict.of(ok, q, "; ".join(f"{g[0]['test'].path}, R={_g(g[0]['ratio'])}: " + ", ".join(
        f"{_bond(c['test'])} -> {_g(c['depsv'])}" for c in g) for g in groups),
        min(_increasing_margin([c["depsv"] for c in g]) for g in groups))


# -- evaluators: section 5 (fabric, Figs 11-13) -----------------------------------------------------

def fabric_change(pool, quantity: str, min_fraction: float = 1.0) -> Verdict:
    """Figs 11-12, Conclusion (3): fabric before (start) against after (end) the first wetting.

    ``contacts``: M(theta) larger in ``min_fraction`` of the bins and in total; ``rho``: mean rho larger
    and rho(theta) larger in ``min_fraction`` of the bins; ``anisotropy``: fabric anisotropy larger.
    Margin (smallest over tests): for contacts and rho, the smaller of the bin share's margin
    (``_share_margin`` of the per-bin increase over the mean before) and the relative increase of the
    total (mean); for anisotropy ``(a_after - a_before) / max(a_before, a_after)``.
    """
    q = {"contacts": "M(theta) after > before", "rho": "rho after > before",
         "anisotropy": "fabric anisotropy a after > before"}[quantity]
    oks, vals, margins = [], [], []
    for t in (t for t in pool if t.wets):
        c = t.collapse()
        f0, f1 = t.fabric(c["start"]), t.fabric(c["end"])
        if f0 is None:
            continue
        if quantity == "contacts":
            share = float(np.mean(f1["M"] > f0["M"]))
            oks.append(share >= min_fraction and f1["M"].sum() > f0["M"].sum())
            m0 = float(np.mean(f0["M"])) or 1.0
            margins.append(min(_share_margin(f1["M"] - f0["M"], min_fraction, m0),
                               float(f1["M"].sum() - f0["M"].sum()) / (m0 * f0["M"].size)))
            vals.append(f"{t.test_id}: {share:.0%} of bins, total {f0['M'].sum():g} -> {f1['M'].sum():g}")
        elif quantity == "rho":
            ok = np.isfinite(f0["rho"]) & np.isfinite(f1["rho"])
            share = float(np.mean(f1["rho"][ok] > f0["rho"][ok])) if ok.any() else 0.0
            oks.append(share >= min_fraction and f1["rho_mean"] > f0["rho_mean"])
            r0 = abs(float(f0["rho_mean"])) or 1.0
            margins.append(min(_share_margin(f1["rho"][ok] - f0["rho"][ok], min_fraction, r0) if ok.any() else -1.0,
                               float(f1["rho_mean"] - f0["rho_mean"]) / r0))
            vals.append(f"{t.test_id}: {share:.0%} of bins, mean {_g(f0['rho_mean'])} -> {_g(f1['rho_mean'])}")
        else:
            oks.append(f1["a"] > f0["a"])
            margins.append(float(f1["a"] - f0["a"]) / (max(abs(f0["a"]), abs(f1["a"])) or 1.0))
            vals.append(f"{t.test_id}: {_g(f0['a'])} -> {_g(f1['a'])}")
    if not oks:
        return _not_run(q, "needs a wetting test with contact_normals / rho_by_angle (not in lab CSV)")
    tail = f" (needs >= {min_fraction:.0%})" if quantity != "anisotropy" else ""
    return Verdict.of(all(oks), q, "; ".join(vals) + tail, min(margins))


def fabric_similar_unwetted(pool, ratio: float) -> Verdict:
    """Fig 13: total-variation distance of contact normals after collapse (B) from the un-wetted
    specimen at the same axial strain from the start of shear (B', interpolated between its records),
    against that of the state before collapse (A). Margin: ``ratio - TV(B, B') / TV(A, B')``."""
    q = "TV(B, B') / TV(A, B')"
    wet = _shear_wets(pool)
    plain = [t for t in pool if t.shears and not t.wets and t.initial_bond > 0]
    oks, vals, margins = [], [], []
    for c in wet:
        t = c["test"]
        ref = next((r for r in plain if r.path == t.path and same_value(r.initial_bond, t.initial_bond)), None)
        fa, fb = t.fabric(c["start"]), t.fabric(c["end"])
        if ref is None or fa is None:
            continue
        cur = t.shear_curve()
        eb = float(cur["eps1"][cur["index"] == c["end"]][0])
        fr = ref.fabric_at_shear_strain(eb)
        if fr is None:
            continue
        dab, dbb = _tv(fa["M"], fr["M"]), _tv(fb["M"], fr["M"])
        oks.append(dbb <= ratio * dab)
        margins.append(ratio - dbb / dab if dab > 0 else (-1.0 if dbb > 0 else 0.0))
        vals.append(f"{t.test_id} vs {ref.test_id} at eps1 = {_g(eb)}: TV(B,B') = {_g(dbb)}, TV(A,B') = {_g(dab)}")
    if not oks:
        return _not_run(q, "needs a shear test wetted and an un-wetted one with the same bond, with contact_normals")
    return Verdict.of(all(oks), q, "; ".join(vals) + f" (limit ratio {ratio})", min(margins))


def all_of(results: dict[str, Verdict], claims: list[str]) -> Verdict:
    """A conclusion holds when every statement it summarises holds; any failure fails it; otherwise,
    if a statement was not run, it is not run."""
    sub = {c: results[c].verdict for c in claims}
    vals = ", ".join(f"{c}: {v}" for c, v in sub.items())
    margins = [results[c].margin for c in claims]
    if FAILS in sub.values():
        return Verdict(FAILS, "verdicts of the statements", vals, min(m for m in margins if math.isfinite(m)))
    if NOT_RUN in sub.values():
        return Verdict(NOT_RUN, "verdicts of the statements", vals)
    return Verdict(HOLDS, "verdicts of the statements", vals, min(margins))


EVALUATORS = {f.__name__: f for f in (
    converge_high_p, yield_stress_increases, collapse_increases_with_bond, collapse_depends_on_p,
    interior_maximum, max_near_yield, near_reference_curve, release_rate, bonding_stress,
    shear_stronger_with_bond, peak_strength_increases, collapse_strains_vs_ratio, post_wet_follows_reference,
    epsv_collapse_increases_with_bond, fabric_change, fabric_similar_unwetted)}
