"""Claims scored over replicates (reports/ensemble.py): the t interval, the three verdicts on synthetic
replicates with known means and spreads, the margins' agreement with the single-specimen verdicts, and
the report built from a directory of replicate files (SYNTHETIC, tests/report_fixtures.py)."""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

import netCDF4
import numpy as np
import pytest
from dem_lab.reports import build_report, evaluate, load_claims, load_programme
from dem_lab.reports.claims import FAILS, HOLDS, NOT_RUN, Verdict
from dem_lab.reports.ensemble import (
    INCONCLUSIVE,
    combine,
    evaluate_ensemble,
    merge_values,
    replicate_pools,
    t975,
    t_interval,
)

try:
    import report_fixtures as rf
except ModuleNotFoundError:      # tests/ collected as a package
    from tests import report_fixtures as rf

CLAIMS = load_claims()


def test_t_interval_covers_the_mean_95_percent_of_the_time():
    rng = np.random.default_rng(0)
    for n in (3, 5, 8, 45):
        hits = 0
        for _ in range(4000):
            _, lo, hi = t_interval(rng.normal(1.0, 2.0, n))
            hits += lo <= 1.0 <= hi
        assert 0.94 <= hits / 4000 <= 0.96, (n, hits / 4000)
    assert t975(200) == pytest.approx(1.972, abs=2e-3) and 1.96 < t975(10_000) < t975(200)
    with pytest.raises(ValueError, match="df"):
        t975(0)


def _verdicts(margins):
    return [Verdict.of(m > 0, "q", f"value {m:.3f}", m) if m is not None else Verdict(NOT_RUN, "q", "absent")
            for m in margins]


@pytest.mark.parametrize("margins, expected", [
    ([0.2, 0.25, 0.3, 0.35, 0.4], HOLDS),              # mean 0.3, sd 0.08: interval [0.20, 0.40]
    ([-0.2, -0.25, -0.3, -0.35, -0.4], FAILS),         # the mirror image
    ([0.3, -0.1, 0.2, -0.2, 0.1], INCONCLUSIVE),       # mean 0.06, sd 0.21: straddles 0
    ([0.5, 0.4, -0.4, 0.45, 0.5], INCONCLUSIVE),       # 4 of 5 hold, but the spread reaches 0
    ([0.3, None, 0.25, 0.35, None], HOLDS),            # counted over the 3 that ran
    ([0.3, None, None, None, None], INCONCLUSIVE),     # one replicate is no interval
    ([None, None, None], NOT_RUN),
])
def test_ensemble_verdict_from_known_means_and_spreads(margins, expected):
    v = combine(_verdicts(margins))
    assert v.verdict == expected
    ran = [m for m in margins if m is not None]
    assert v.n == len(ran) and v.replicates == len(margins)
    if len(ran) >= 2:
        m, lo, hi = t_interval(ran)
        assert (v.margin, v.margin_low, v.margin_high) == pytest.approx((m, lo, hi))


def test_one_specimen_keeps_its_verdict_and_says_so():
    (single,) = _verdicts([-0.01])
    v = combine([single])
    assert (v.verdict, v.note, v.margin) == (FAILS, "1 specimen", single.margin)


def test_varying_numbers_become_mean_and_interval():
    texts = ["20 N: 0.010 @ 1 kPa, 0.030 @ 10 kPa (wet_Ps20_p1_r0)",
             "20 N: 0.014 @ 1 kPa, 0.034 @ 10 kPa (wet_Ps20_p1_r1)"]
    out = merge_values(texts)
    m, lo, hi = t_interval([0.010, 0.014])
    assert out.startswith(f"20 N: {m:.4g} [{lo:.4g}, {hi:.4g}] @ 1 kPa")
    assert "(wet_Ps20_p1)" in out
    assert merge_values(["a 1", "b 2"]) == "r0: a 1 | r1: b 2"     # different texts are listed


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    """The synthetic programme written once per trend (+1: the seed's trends, -1: each reversed)."""
    root = tmp_path_factory.mktemp("sources")
    return {t: rf.write_programme(root / f"trend{t}", trend=t, thickness=0.011) for t in (1, -1)}


def _as_replicate(test, r: int, k: int):
    attrs = {**test.attrs, "test_id": f"{test.test_id}_r{r}", "replicate": r, "replicates": k,
             "replicate_of": test.test_id, "seed": r}
    return replace(test, test_id=attrs["test_id"], rec=dict(test.rec), attrs=attrs)


def _replicates(sources, trends: list[int]) -> list:
    """The synthetic programme once per replicate, replicate ``r`` with trend ``trends[r]`` (in memory)."""
    loaded = {t: load_programme(sources[t]).tests for t in set(trends)}
    return [_as_replicate(t, r, len(trends)) for r, trend in enumerate(trends) for t in loaded[trend]]


def _replicate_dir(sources, out: Path, trends: list[int]) -> Path:
    """The same as files: each source file copied with its replicate attrs set (netCDF4, in place)."""
    out.mkdir(parents=True)
    for r, trend in enumerate(trends):
        for f in sorted(sources[trend].glob("*.nc")):
            target = out / f"{f.stem}_r{r}.nc"
            shutil.copyfile(f, target)
            with netCDF4.Dataset(target, "a") as nc:
                nc.setncatts({"test_id": f"{f.stem}_r{r}", "replicate": r, "replicates": len(trends),
                              "replicate_of": f.stem, "seed": r})
    return out


def test_replicates_of_the_seed_trends_hold_and_reversed_ones_do_not(sources):
    holds = evaluate_ensemble(CLAIMS, _replicates(sources, [1, 1, 1]))
    single = evaluate(CLAIMS, load_programme(sources[1]).tests)
    for cid, v in holds.items():
        assert v.verdict == single[cid].verdict, cid        # identical replicates: a point interval
        assert v.replicates == 3 and v.n == (3 if v.verdict != NOT_RUN else 0), cid
    flipped = evaluate_ensemble(CLAIMS, _replicates(sources, [-1, -1, -1]))
    assert {k for k, v in flipped.items() if v.verdict == FAILS} >= {"f6b_collapse_max_intermediate_p",
                                                                     "f6b_collapse_increases_with_Ps"}
    mixed = evaluate_ensemble(CLAIMS, _replicates(sources, [1, -1, 1, -1]))
    assert mixed["f6b_collapse_max_intermediate_p"].verdict == INCONCLUSIVE
    assert mixed["c1"].verdict == INCONCLUSIVE


def test_every_margin_agrees_with_its_verdict_on_both_trends(sources):
    for trend in (1, -1):
        for cid, v in evaluate(CLAIMS, load_programme(sources[trend]).tests).items():
            if v.verdict == NOT_RUN:
                assert math.isnan(v.margin), cid
            else:
                assert (v.margin > 0) == (v.verdict == HOLDS), (cid, v.margin, v.verdict)


def test_pools_put_each_replicate_apart_and_single_tests_in_every_pool(sources):
    single = replace(load_programme(sources[1]).tests[0], test_id="single_test")
    pools = replicate_pools(_replicates(sources, [1, 1]) + [single])
    assert len(pools) == 2
    for r, pool in enumerate(pools):
        ids = {t.test_id for t in pool}
        assert "single_test" in ids and all(i.endswith(f"_r{r}") for i in ids - {"single_test"})


def test_report_of_replicates_shows_ensemble_verdicts(sources, tmp_path):
    d = _replicate_dir(sources, tmp_path / "run", [1, -1, 1])
    page = build_report(d)
    claims = json.loads((page.parent / "claims.json").read_text())["dem"]
    assert claims["c1"]["verdict"] == INCONCLUSIVE and claims["c1"]["replicates"] == 3
    assert len(claims["f6b_collapse_max_intermediate_p"]["per_replicate"]) == 3
    html = page.read_text()
    assert "inconclusive" in html and "95 % t interval over 3 replicates" in html


def test_two_runs_on_different_seeds_pool_by_specimen(sources):
    """More replicates of the same tests from a second run (its own replicate numbers 0..k-1, other
    seeds) join the first run's: one pool per specimen seed."""
    first = _replicates(sources, [1, 1])
    second = [replace(t, attrs={**t.attrs, "seed": t.attrs["seed"] + 2}) for t in _replicates(sources, [1, 1])]
    pools = replicate_pools(first + second)
    assert len(pools) == 4 and sorted(len(p) for p in pools) == [len(first) // 2] * 4
    assert evaluate_ensemble(CLAIMS, first + second)["c1"].n == 4
