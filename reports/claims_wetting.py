"""Evaluators of the seed's section 4.2 claims: isotropic compression and wetting at constant mean
stress (Figs. 6-7, 11; the Kaolin-clay statements of section 4.1). Each returns a
:class:`~reports.claim_kit.Verdict` whose margin is > 0 exactly when the claim holds (docs/reports.md).
"""

from __future__ import annotations

import math

import numpy as np

from dem_lab.bonding import bonding_stress as eq4_bonding_stress

from .claim_kit import (
    Verdict,
    _bond,
    _collapses,
    _control,
    _curves,
    _g,
    _increasing,
    _increasing_margin,
    _iso,
    _not_run,
    _settled,
    yield_stress,
)
from .records import interp_log, same_value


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


def collapse_increases_with_bond(pool, min_collapse_fraction: float = 0.0, p_kPa: float | None = None,
                                 over_p: str = "min") -> Verdict:
    """Fig 6b: collapse de at the same wetting p, increasing with the initial bond. Stresses where every
    collapse is below ``min_collapse_fraction`` of the largest are too small to judge and skipped.
    With ``p_kPa`` only the wetting stress within 5 % of it is judged (the seed's example: FD > F'D at
    98 kPa). Margin, ``over_p = "min"``: the smallest step of de between bonds (over the judged
    stresses) / largest de there. ``over_p = "mean"``: for each pair of consecutive bonds, the mean
    over the judged stresses of the paired step ``de(larger bond) - de(smaller bond)`` (the same
    specimen wetted at the same p), / largest de; the smallest over the pairs: "larger for the larger
    P_s" as the effect over the stresses, where stresses below every bond's yield stress (both bonds
    still at e0, collapsing alike) add a step near 0 rather than deciding the claim alone."""
    if over_p not in ("min", "mean"):
        raise ValueError(f"over_p = {over_p!r}: 'min' or 'mean'")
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
    vals = "; ".join(f"p = {_g(g[0]['p'])} kPa: " + ", ".join(f"{_bond(c['test'])} -> {_g(c['de'])}" for c in g)
                     + ("" if g in judged else " (too small, skipped)") for g in groups)
    if over_p == "mean":
        steps = _paired_steps(judged)
        margin = min((float(np.mean(d)) / big for d in steps.values()), default=-1.0)
        vals += "; mean step over p: " + ", ".join(f"{lo:g} -> {hi:g}: {_g(np.mean(d))}"
                                                   for (lo, hi), d in steps.items())
        return Verdict.of(margin > 0, q, vals, margin)
    ok = bool(judged) and all(_increasing([c["de"] for c in g]) for g in judged)
    margin = min((_increasing_margin([c["de"] for c in g]) for g in judged), default=-1.0)
    return Verdict.of(ok, q, vals, margin)


def _paired_steps(groups: list[list[dict]]) -> dict[tuple[float, float], list[float]]:
    """``{(bond, next larger bond): [de(larger) - de(smaller) at each stress where both wetted]}`` over
    ``groups`` (the collapses at one stress each, sorted by bond)."""
    steps: dict[tuple[float, float], list[float]] = {}
    for g in groups:
        for a, b in zip(g[:-1], g[1:], strict=True):
            steps.setdefault((a["test"].initial_bond, b["test"].initial_bond), []).append(b["de"] - a["de"])
    return dict(sorted(steps.items()))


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


