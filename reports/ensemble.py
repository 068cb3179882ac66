"""Claims scored over replicates: the margin of each claim with a 95 % Student-t interval.

A DEM answer from one specimen is one draw. A programme test with ``replicates = k`` runs on ``k``
specimens (docs/programmes.md); replicate ``r`` of every test is made on the same specimen (seed), so
a claim that compares tests (P_s = 0 against 20 N, p = 10 against 2000 kPa) is evaluated on each
specimen's tests as a paired comparison. Every evaluator of ``reports.claims`` returns a *margin*
that is > 0 exactly when its criterion holds on those tests; over the replicates that ran, the margin
has a mean ``m`` and the 95 % interval ``m +- t_{0.975, n-1} s / sqrt(n)`` (Student t, ``s`` the sample
standard deviation). The ensemble verdict is

* ``holds`` when the whole interval is above 0 (the claim holds beyond the replicate scatter),
* ``does not hold`` when it is below 0 (its opposite does),
* ``inconclusive`` otherwise, or when fewer than two replicates ran,
* ``not run`` when no replicate could evaluate it.

A conclusion (``all_of``) does not hold when one of its statements does not hold; otherwise it is not
run, inconclusive or holds by the same precedence. A directory without replicates gives the
single-specimen verdicts of ``reports.claims``, marked "1 specimen".
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field, replace

import numpy as np

from .claims import FAILS, HOLDS, NOT_RUN, Claim, Verdict, evaluate

INCONCLUSIVE = "inconclusive"
LEVEL = 0.95

# two-sided 95 % quantiles t_{0.975, df} of Student's t distribution (any statistics table)
_T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262, 10: 2.228,
         11: 2.201, 12: 2.179, 13: 2.160, 14: 2.145, 15: 2.131, 16: 2.120, 17: 2.110, 18: 2.101, 19: 2.093,
         20: 2.086, 21: 2.080, 22: 2.074, 23: 2.069, 24: 2.064, 25: 2.060, 26: 2.056, 27: 2.052, 28: 2.048,
         29: 2.045, 30: 2.042, 40: 2.021, 60: 2.000, 120: 1.980}


def t975(df: int) -> float:
    """``t_{0.975, df}``; between the tabulated degrees of freedom, linear in ``1 / df``."""
    if df < 1:
        raise ValueError(f"df = {df!r}: a t interval needs at least 2 values (df >= 1)")
    if df in _T975:
        return _T975[df]
    keys = sorted(_T975)
    if df > keys[-1]:
        lo, hi, t_lo, t_hi = keys[-1], math.inf, _T975[keys[-1]], 1.960
    else:
        lo = max(k for k in keys if k < df)
        hi = min(k for k in keys if k > df)
        t_lo, t_hi = _T975[lo], _T975[hi]
    w = (1 / lo - 1 / df) / (1 / lo - (0.0 if hi == math.inf else 1 / hi))
    return t_lo + w * (t_hi - t_lo)


def t_interval(values) -> tuple[float, float, float]:
    """``(mean, low, high)`` of the 95 % Student-t interval of the mean of ``values`` (n >= 2)."""
    x = np.asarray(values, float)
    m = float(np.mean(x))
    half = t975(x.size - 1) * float(np.std(x, ddof=1)) / math.sqrt(x.size)
    return m, m - half, m + half


def verdict_of_interval(lo: float, hi: float) -> str:
    """``holds`` above 0, ``does not hold`` below 0, else ``inconclusive``."""
    if lo > 0:
        return HOLDS
    if hi < 0:
        return FAILS
    return INCONCLUSIVE


@dataclass(frozen=True)
class EnsembleVerdict:
    """A claim over replicates: the verdict, the margin's mean and 95 % interval, and each replicate's
    :class:`~dem_lab.reports.claims.Verdict` (``None`` where it was not run)."""

    verdict: str
    quantity: str
    values: str
    n: int                                  # replicates that evaluated the claim
    replicates: int                         # replicates in the directory
    margin: float = math.nan
    margin_low: float = math.nan
    margin_high: float = math.nan
    per_replicate: tuple = field(default_factory=tuple)
    scored_on: str = ""                     # the specimens, boundary and stage control the claim was scored on

    @property
    def note(self) -> str:
        if self.replicates == 1:
            return "1 specimen"
        if self.n < 2:
            return f"{self.n} of {self.replicates} replicates ran"
        return (f"margin {_g(self.margin)} [{_g(self.margin_low)}, {_g(self.margin_high)}], "
                f"95 % t interval over {self.n} replicates")


def _g(x: float) -> str:
    return f"{x:.3g}"


def replicate_index(test) -> tuple[int, int]:
    """``(replicate, replicates)`` of a test from its attrs (a file without them: ``(0, 1)``)."""
    a = getattr(test, "attrs", {}) or {}
    try:
        return int(a.get("replicate", 0)), int(a.get("replicates", 1))
    except (TypeError, ValueError):
        return 0, 1


def replicate_pools(tests) -> list[list]:
    """The tests of each replicated specimen: one pool per specimen seed (attr ``seed``) among the tests
    run with ``replicates > 1``, in seed order; a test run once (``replicates = 1``) belongs to every
    pool. Within one programme run replicate ``r`` is the seed ``seed + r`` of every test, so the pools
    are the replicates; keyed by seed, the files of two runs on different seeds (more replicates of the
    same tests) pool together."""
    seeds = sorted({_seed(t) for t in tests if replicate_index(t)[1] > 1})
    if not seeds:
        return [list(tests)]
    pools = {s: [] for s in seeds}
    for t in tests:
        for s in (seeds if replicate_index(t)[1] == 1 else [_seed(t)]):
            pools[s].append(t)
    return [pools[s] for s in seeds]


def _seed(test) -> int:
    a = getattr(test, "attrs", {}) or {}
    try:
        return int(a.get("seed", replicate_index(test)[0]))
    except (TypeError, ValueError):
        return replicate_index(test)[0]


def evaluate_ensemble(claims: list[Claim], tests) -> dict[str, EnsembleVerdict]:
    """Every claim scored over the replicates of ``tests`` (module docstring)."""
    pools = replicate_pools(tests)
    per = [evaluate(claims, pool) for pool in pools]
    out: dict[str, EnsembleVerdict] = {}
    by_id = {c.id: c for c in claims}
    for c in claims:
        if c.evaluator != "all_of":
            out[c.id] = combine([p[c.id] for p in per])
    for c in claims:
        if c.evaluator == "all_of":
            out[c.id] = conjunction({k: out[k] for k in c.params["claims"]}, [p[c.id] for p in per])
    for c in claims:
        parts = [by_id[k] for k in c.params["claims"]] if c.evaluator == "all_of" else [c]
        used = [t for part in parts for pool, p in zip(pools, per, strict=True) if p[part.id].verdict != NOT_RUN
                for t in pool if "*" in part.figures or t.feeds(part.figures)]
        out[c.id] = replace(out[c.id], scored_on=scored_on(used))
    return out


def scored_on(tests) -> str:
    """What a claim was scored on, from the attrs of the tests that fed it: the number of specimens
    (distinct seeds), their discs, boundary and stage control, e.g. ``8 specimens (seeds 0-7) of 200
    discs, periodic, duration 0.001 s``; lab tests are named by their file."""
    dem = [t for t in tests if getattr(t, "origin", "DEM") == "DEM"]
    if not dem:
        return ", ".join(sorted({f"lab file {t.origin}" for t in tests}))
    seeds = sorted({_seed(t) for t in dem})

    def each(key, default="?"):
        return "/".join(sorted({str((t.attrs or {}).get(key, default)) for t in dem}))
    span = f"seed {seeds[0]}" if len(seeds) == 1 else (
        f"seeds {seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else
        "seeds " + ", ".join(map(str, seeds)))
    rates = sorted({st["inertial_number"] for t in dem for st in _stages(t) if "inertial_number" in st})
    loading = f", loading at constant rate I = {'/'.join(f'{r:g}' for r in rates)}" if rates else ""
    return (f"{len(seeds)} specimen{'s' if len(seeds) != 1 else ''} ({span}) of {each('specimen_n')} discs, "
            f"{each('boundary', 'walls')}, stage control {each('stage_control')}{loading}")


def _stages(test) -> list[dict]:
    """The programme stages of a test (attr ``test_json``, docs/programmes.md); [] where absent."""
    try:
        stages = json.loads((test.attrs or {}).get("test_json", "{}")).get("stages", [])
    except (TypeError, ValueError, AttributeError):
        return []
    return [st for st in stages if isinstance(st, dict)] if isinstance(stages, list) else []


def combine(verdicts: list[Verdict]) -> EnsembleVerdict:
    """One claim's verdicts on the replicates -> the ensemble verdict (module docstring)."""
    ran = [v for v in verdicts if v.verdict != NOT_RUN]
    k = len(verdicts)
    per = tuple(v if v.verdict != NOT_RUN else None for v in verdicts)
    if not ran:
        return EnsembleVerdict(NOT_RUN, verdicts[0].quantity, verdicts[0].values, 0, k, per_replicate=per)
    if k == 1:
        v = ran[0]
        return EnsembleVerdict(v.verdict, v.quantity, v.values, 1, 1, v.margin, v.margin, v.margin, per)
    values = merge_values([v.values for v in ran])
    if len(ran) < 2:
        return EnsembleVerdict(INCONCLUSIVE, ran[0].quantity, values, 1, k, ran[0].margin, per_replicate=per)
    m, lo, hi = t_interval([v.margin for v in ran])
    return EnsembleVerdict(verdict_of_interval(lo, hi), ran[0].quantity, values, len(ran), k, m, lo, hi, per)


def conjunction(parts: dict[str, EnsembleVerdict], verdicts: list[Verdict]) -> EnsembleVerdict:
    """An ``all_of`` conclusion from the ensemble verdicts of its statements."""
    sub = {name: v.verdict for name, v in parts.items()}
    for verdict in (FAILS, NOT_RUN, INCONCLUSIVE):
        if verdict in sub.values():
            break
    else:
        verdict = HOLDS
    k = max((v.replicates for v in parts.values()), default=1)
    n = min((v.n for v in parts.values()), default=0)
    values = ", ".join(f"{name}: {v}" for name, v in sub.items())
    per = tuple(v if v.verdict != NOT_RUN else None for v in verdicts)
    return EnsembleVerdict(verdict, "ensemble verdicts of the statements", values, n, k, per_replicate=per)


_NUMBER = re.compile(r"(?<![\w.])[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
_REPLICATE_ID = re.compile(r"_r\d+\b")


def merge_values(texts: list[str]) -> str:
    """The replicates' value texts as one: where they differ only in their numbers, each number that
    differs becomes ``mean [low, high]`` (the 95 % t interval) and the rest stays; otherwise the texts
    are listed per replicate. Replicate suffixes of test ids (``_r3``) are dropped first."""
    texts = [_REPLICATE_ID.sub("", t) for t in texts]
    shapes = {_NUMBER.sub("#", t) for t in texts}
    if len(texts) < 2 or len(shapes) != 1:
        return " | ".join(f"r{k}: {t}" for k, t in enumerate(texts))
    numbers = [[float(x) for x in _NUMBER.findall(t)] for t in texts]
    parts = _NUMBER.split(texts[0])
    out = [parts[0]]
    for i, column in enumerate(zip(*numbers, strict=True)):
        if all(x == column[0] for x in column):
            out.append(_NUMBER.findall(texts[0])[i])
        else:
            m, lo, hi = t_interval(column)
            out.append(f"{m:.4g} [{lo:.4g}, {hi:.4g}]")
        out.append(parts[i + 1])
    return "".join(out)
