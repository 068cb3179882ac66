"""Claims decide where their figure would: SYNTHETIC replicates with a known effect and known record
noise, scored over the ensemble (reports/claims.py effect sizes, reports/ensemble.py t intervals).

Each specimen's records are a smooth model curve plus independent record-to-record noise of the size a
quick DEM shear stage shows (the stress ratio moves by about 0.3 from one record to the next,
docs/reports.md "Curves"). No simulation is run; none of these numbers is a measurement."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import xarray as xr
from dem_lab.reports import load_claims
from dem_lab.reports.claims import FAILS, HOLDS
from dem_lab.reports.ensemble import INCONCLUSIVE, evaluate_ensemble
from dem_lab.reports.records import Test as Records

CLAIMS = [c for c in load_claims() if c.id in (
    "f8_stronger_with_Ps", "k41_strength_increases_with_suction", "f6b_collapse_max_intermediate_p",
    "f7_rate_smaller_at_high_Ps")]
K = 8                     # specimens (replicates)
NOISE = 0.15              # sd of the stress ratio's record noise: neighbours differ by about 0.2-0.3


def _test(test_id, r, figures, path, bond, stages):
    """A DEM Test of replicate ``r`` from ``stages``: a list of (kind, {column: array}) of equal lengths;
    the last record of each stage closes it."""
    cols = {k: [] for k in ("stage", "stage_index", "end_of_stage", "p", "q", "stress_ratio", "eps1", "eps3",
                            "epsv", "e")}
    bonds = []
    for i, (kind, c) in enumerate(stages):
        n = len(c["p"])
        cols["stage"] += [kind] * n
        cols["stage_index"] += [i] * n
        cols["end_of_stage"] += [0] * (n - 1) + [1]
        for k in ("p", "q", "stress_ratio", "eps1", "eps3", "epsv", "e"):
            cols[k] += list(np.broadcast_to(np.asarray(c.get(k, 0.0), float), n))
        bonds += list(np.broadcast_to(np.asarray(c.get("bond", bond), float), n))
    attrs = {"replicate": r, "replicates": K, "replicate_of": test_id, "seed": r, "specimen_n": 200,
             "boundary": "periodic", "stage_control": "SYNTHETIC"}
    return Records(f"{test_id}_r{r}", "DEM", {k: np.array(v) for k, v in cols.items()}, np.array(bonds),
                figures=frozenset(figures), path=path, initial_bond=float(bond), attrs=attrs)


def _shear(r, path, bond, offset, rng):
    """Shear to 10 % axial strain, 60 records: R = 1 + 1.2 (1 - exp(-eps / 0.02)) + offset + noise."""
    eps = np.linspace(0.0017, 0.10, 60)
    ratio = 1 + 1.2 * (1 - np.exp(-eps / 0.02)) + offset + rng.normal(0, NOISE, eps.size)
    consolidate = {"p": [196.0], "stress_ratio": [1.0], "eps1": [0.0], "e": [0.23]}
    shear = {"p": np.full(eps.size, 196.0), "stress_ratio": ratio, "eps1": eps, "e": np.full(eps.size, 0.23)}
    return _test(f"shear_{path}_Ps{bond}", r, "8", path, bond, [("compress", consolidate), ("shear", shear)])


def shear_replicates(effect: float, seed: int = 0) -> list[Records]:
    """K specimens, each sheared at P_s = 0 and 5 N on both paths; the bonded curve lies ``effect`` above
    the unbonded one, plus a specimen offset shared by the pair (paired) and independent record noise."""
    rng = np.random.default_rng(seed)
    out = []
    for r in range(K):
        for path in ("constant_p", "constant_sigma3"):
            specimen = rng.normal(0, 0.1)
            out += [_shear(r, path, 0, specimen, rng), _shear(r, path, 5, specimen + effect, rng)]
    return out


@pytest.mark.parametrize("effect, expected", [(0.3, HOLDS), (-0.3, FAILS)])
def test_bonded_shear_above_unbonded_decides_stronger_with_ps(effect, expected):
    v = evaluate_ensemble(CLAIMS, shear_replicates(effect))
    assert v["f8_stronger_with_Ps"].verdict == expected
    assert v["k41_strength_increases_with_suction"].verdict == expected
    assert v["f8_stronger_with_Ps"].n == K
    assert "8 specimens (seeds 0-7) of 200 discs, periodic" in v["f8_stronger_with_Ps"].scored_on


def test_no_shear_effect_is_not_called_stronger():
    outcomes = [evaluate_ensemble(CLAIMS, shear_replicates(0.0, seed))["f8_stronger_with_Ps"].verdict
                for seed in range(10)]
    # a 95 % interval: about one false "holds" in 20 draws. The claim needs both paths (the smaller
    # effect), so a null effect leans below 0: "does not hold" is as right as "inconclusive"
    assert outcomes.count(HOLDS) <= 1
    assert outcomes.count(INCONCLUSIVE) + outcomes.count(FAILS) >= 9


def test_mean_difference_decides_where_a_single_quantile_would_not():
    """The same jagged curves (effect 0.3, record noise 0.15) scored by the old statistic, the
    difference at the 20 % quantile of the strain grid: its interval is several times wider."""
    tests = shear_replicates(0.3)
    grid = np.linspace(0.005, 0.10, 60)
    q20, mean = [], []
    for r in range(K):
        by = {t.initial_bond: t.shear_curve() for t in tests if t.attrs["seed"] == r and t.path == "constant_p"}
        hi, lo = (np.interp(grid, by[b]["eps1"], by[b]["stress_ratio"]) for b in (5, 0))
        d = hi - lo
        q20.append(np.sort(d)[12])
        mean.append(d.mean())
    assert np.std(mean, ddof=1) < 0.5 * np.std(q20, ddof=1)
    assert np.mean(q20) < 0.3 < np.mean(mean) + 0.1         # the quantile is biased low by the noise


def _wet(r, bond, p, de, rng, late: float):
    """Isotropic wetting at ``p``: e falls by ``de`` while P_s is released to 0 in 10 increments; a share
    ``late`` of the collapse comes in the second half of the release."""
    e0 = 0.26
    frac = np.linspace(0.1, 1.0, 10)
    prog = np.where(frac <= 0.5, (1 - late) * frac / 0.5, (1 - late) + late * (frac - 0.5) / 0.5)
    comp = {"p": [p], "e": [e0]}
    wet = {"p": np.full(10, p), "e": e0 - de * prog, "bond": bond * (1 - frac)}
    t = _test(f"wet_Ps{bond}_p{p}", r, ("6b", "7"), "isotropic", bond, [("compress", comp), ("wet", wet)])
    t.wet_p = float(p)
    return t


def wet_replicates(hump: float, late: float, seed: int = 0, noise: float = 0.004) -> list[Records]:
    """K specimens wetted at 1, 10, 98, 400 kPa from 5 and 20 N: de = 0.02 + hump at 10 and 98 kPa,
    0.02 at the ends, plus independent noise (sd ``noise``) on every collapse."""
    rng = np.random.default_rng(seed)
    out = []
    for r in range(K):
        for bond in (5, 20):
            for p in (1, 10, 98, 400):
                de = 0.02 + (hump if p in (10, 98) else 0.0) + rng.normal(0, noise)
                out.append(_wet(r, bond, p, de, rng, late))
    return out


def test_collapse_peak_inside_the_range_decides_the_interior_maximum():
    assert evaluate_ensemble(CLAIMS, wet_replicates(0.015, 0.6))["f6b_collapse_max_intermediate_p"].verdict == HOLDS
    assert evaluate_ensemble(CLAIMS, wet_replicates(0.0, 0.6))["f6b_collapse_max_intermediate_p"].verdict == FAILS


@pytest.mark.parametrize("late, expected", [(0.7, HOLDS), (0.3, FAILS)])
def test_late_collapse_decides_the_release_rate(late, expected):
    assert evaluate_ensemble(CLAIMS, wet_replicates(0.01, late))["f7_rate_smaller_at_high_Ps"].verdict == expected


def _ramp_hold(r, p, e_moving, e_held):
    """The saturated curve under constant-rate loading, one test per stress: a ramp to ``p`` that ends
    moving (end_reason ``stress``, not a state) and a hold at ``p`` to ``e_held``."""
    t = _test(f"sat_p{p}", r, ("6b",), "isotropic", 0, [("set_adhesion", {"p": [0.0], "e": [0.262]}),
                                                       ("compress", {"p": [p], "e": [e_moving]}),
                                                       ("compress", {"p": [p], "e": [e_held]})])
    t.attrs["stage_control"] = "equilibrium"
    t.attrs["test_json"] = json.dumps({"stages": [{"stage": "compress", "p_kPa": p, "inertial_number": 0.001}]})
    t.ds = xr.Dataset({"end_reason": ("record", np.array(["set", "stress", "equilibrium"]))})
    return t


def _flat_saturated(r):
    """A saturated curve under another control (1 ms stages) that jams at the first load: flat."""
    ps = [1.0, 10.0, 98.0, 1000.0]
    t = _test("iso_Ps0", r, ("6a",), "isotropic", 0, [("compress", {"p": [p], "e": [0.225]}) for p in ps])
    t.attrs["stage_control"] = "duration 0.001 s"
    return t


def rate_protocol_replicates(offset: float, seed: int = 0, noise: float = 0.002) -> tuple[list[Records], list]:
    """K specimens: the saturated curve compacts 0.225 -> 0.214 from 1 to 98 kPa under constant rate
    (the ramp ends at 0.262, moving); 20 N wetted at each stress collapses from 0.262 to that curve plus
    ``offset`` (in e) plus noise. Returns the tests and the naive per-specimen statistic
    ``sum |e_after - e_sat(p)| / sum de``."""
    rng = np.random.default_rng(seed)
    e_sat = {1.0: 0.225, 10.0: 0.221, 98.0: 0.214, 1000.0: 0.222}
    out, naive = [], []
    for r in range(K):
        out += [_ramp_hold(r, p, 0.262, e) for p, e in e_sat.items()] + [_flat_saturated(r)]
        dev = de_sum = 0.0
        for p, e in e_sat.items():
            after = e + offset + rng.normal(0, noise)
            wet = {"p": np.full(4, p), "e": np.linspace(0.262, after, 5)[1:], "bond": 20 * (1 - np.arange(1, 5) / 4)}
            t = _test(f"wet_Ps20_p{p:g}", r, ("6b", "7"), "isotropic", 20,
                      [("compress", {"p": [p], "e": [0.262]}), ("wet", wet)])
            t.attrs["stage_control"], t.wet_p = "equilibrium", p
            out.append(t)
            dev, de_sum = dev + abs(after - e), de_sum + 0.262 - after
        naive.append(dev / de_sum)
    return out, naive


@pytest.mark.parametrize("offset, expected", [(0.0, HOLDS), (-0.025, FAILS)])
def test_post_collapse_states_scored_on_the_saturated_curve_of_their_own_control(offset, expected):
    """Collapsed states on the constant-rate saturated curve hold "on the saturated curve"; states denser
    than it by 0.025 (about 0.6 of the collapse) do not. The margins are the naive offset over the
    collapse against the held states: the flat 1 ms curve in the same pool is not the reference, nor
    are the moving ends of the ramps (0.262)."""
    claims = [c for c in load_claims() if c.id == "f6b_after_collapse_on_saturated"]
    tests, naive = rate_protocol_replicates(offset)
    v = evaluate_ensemble(claims, tests)["f6b_after_collapse_on_saturated"]
    assert v.verdict == expected
    tol = claims[0].params["tol"]
    margins = [pr.margin for pr in v.per_replicate]
    assert margins == pytest.approx([(tol - s) / max(tol, s) for s in naive], rel=1e-9)
    assert "loading at constant rate I = 0.001" in v.scored_on


def test_ramp_ends_are_not_settled_states():
    t = _ramp_hold(0, 98.0, 0.262, 0.214)
    p, e = t.compression_curve(settled=True)
    assert p.tolist() == [98.0] and e.tolist() == [0.214]


def bcde_replicates(ranges, offset: float) -> list[Records]:
    """K specimens: a saturated curve falling by ``ranges[r]`` from 1 to 1000 kPa (1 ms stages) and the
    curve B-C-D-E compressed after wetting at 1 kPa, ``offset`` (in e) above it at every stress."""
    out = []
    ps = [1.0, 10.0, 98.0, 1000.0]
    for r, span in enumerate(ranges):
        e_sat = 0.225 - span * np.log10(ps) / 3
        out.append(_test("iso_Ps0", r, ("6a",), "isotropic", 0,
                         [("compress", {"p": [p], "e": [e]}) for p, e in zip(ps, e_sat, strict=True)]))
        wet = {"p": np.full(4, 1.0), "e": np.linspace(0.262, e_sat[0] + offset, 5)[1:],
               "bond": 20 * (1 - np.arange(1, 5) / 4)}
        post = [("compress", {"p": [p], "e": [e + offset]}) for p, e in zip(ps[1:], e_sat[1:], strict=True)]
        t = _test("wet_Ps20_p1_BCDE", r, ("6b",), "isotropic", 20,
                  [("compress", {"p": [1.0], "e": [0.262]}), ("wet", wet), *post])
        t.wet_p = 1.0
        out.append(t)
    for t in out:
        t.attrs["stage_control"] = "duration 0.001 s"
    return out


def test_a_nearly_flat_saturated_curve_does_not_undecide_the_bcde_claim():
    """Every specimen's curve B-C-D-E lies 0.004 off its saturated curve, 0.3-0.4 of that curve's range
    (0.01) on seven specimens and 4 times it on the eighth, whose saturated curve barely moves (0.001).
    Every specimen misses the bar (0.1 of the range); the bounded margin decides it, where ``tol - r``
    (one specimen at -3.9) leaves the interval across 0."""
    claims = [c for c in load_claims() if c.id == "f6b_bcde_on_saturated"]
    ranges = [0.012, 0.010, 0.011, 0.013, 0.010, 0.012, 0.011, 0.001]
    v = evaluate_ensemble(claims, bcde_replicates(ranges, 0.004))["f6b_bcde_on_saturated"]
    assert v.verdict == FAILS and v.n == K
    tol = claims[0].params["tol"]
    r = [tol * (1 - pr.margin) if pr.margin >= 0 else tol / (1 + pr.margin) for pr in v.per_replicate]
    assert r == pytest.approx([0.004 / x for x in ranges], rel=1e-6)    # the statistic: offset over range
    old = [tol - x for x in r]        # the unbounded margin on the same statistic
    lo = np.mean(old) - 2.365 * np.std(old, ddof=1) / np.sqrt(K)
    hi = np.mean(old) + 2.365 * np.std(old, ddof=1) / np.sqrt(K)
    assert lo < 0 < hi
    near = evaluate_ensemble(claims, bcde_replicates(ranges[:-1] + [0.012], 0.0005))["f6b_bcde_on_saturated"]
    assert near.verdict == HOLDS


BOND_CLAIMS = [c for c in load_claims() if c.id == "f6b_collapse_increases_with_Ps"]


def bond_replicates(step: float, seed: int = 0, noise: float = 0.004) -> list[Records]:
    """K specimens wetted at 1, 10, 98, 1000 kPa from 5 and 20 N: de(5 N) = 0.039, 0.039, 0.038, 0.006;
    de(20 N) the same at 1 and 10 kPa (both bonds still at e0: alike) and ``step`` larger at 98 and
    1000 kPa; independent noise (sd ``noise``) on every collapse."""
    rng = np.random.default_rng(seed)
    base = {1: 0.039, 10: 0.039, 98: 0.038, 1000: 0.006}
    out = []
    for r in range(K):
        for bond in (5, 20):
            for p, de in base.items():
                extra = step if bond == 20 and p >= 98 else 0.0
                out.append(_wet(r, bond, p, de + extra + rng.normal(0, noise), rng, 0.6))
    return out


@pytest.mark.parametrize("step, expected", [(0.012, HOLDS), (-0.012, FAILS)])
def test_mean_paired_step_decides_collapse_increases_with_ps(step, expected):
    v = evaluate_ensemble(BOND_CLAIMS, bond_replicates(step))["f6b_collapse_increases_with_Ps"]
    assert v.verdict == expected and v.n == K


def test_no_bond_effect_is_not_called_an_increase():
    outcomes = [evaluate_ensemble(BOND_CLAIMS, bond_replicates(0.0, seed))["f6b_collapse_increases_with_Ps"].verdict
                for seed in range(10)]
    assert outcomes.count(HOLDS) <= 1


def test_mean_paired_step_is_the_mean_of_the_paired_differences():
    """Each specimen's margin is the mean over the four stresses of de(20 N) - de(5 N), over the
    largest de; the smallest step (the old statistic) on the same data is set by the noise at 1 and
    10 kPa, where the bonds collapse alike, and does not decide the clear step at 98 and 1000 kPa."""
    tests = bond_replicates(0.012)
    v = evaluate_ensemble(BOND_CLAIMS, tests)["f6b_collapse_increases_with_Ps"]
    naive = []
    for r in range(K):
        de = {(t.initial_bond, t.wet_p): t.collapse()["de"] for t in tests if t.attrs["seed"] == r}
        steps = [de[(20.0, p)] - de[(5.0, p)] for p in (1.0, 10.0, 98.0, 1000.0)]
        naive.append(np.mean(steps) / max(de.values()))
    assert [pr.margin for pr in v.per_replicate] == pytest.approx(naive, rel=1e-9)
    old = [replace(c, params={**c.params, "over_p": "min"}) for c in BOND_CLAIMS]
    assert evaluate_ensemble(old, tests)["f6b_collapse_increases_with_Ps"].verdict != HOLDS
