"""Evaluators of the seed's section 4.3 claims: shear with and without adhesion, wetting during
shear and the fabric (Figs. 8-13). Each returns a :class:`~reports.claim_kit.Verdict` whose margin is
> 0 exactly when the claim holds (docs/reports.md).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from .claim_kit import Verdict, _bond, _g, _increasing, _increasing_margin, _not_run, _share_margin, _shear_wets, _tv
from .records import Test, same_value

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

