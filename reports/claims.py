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
from importlib import resources

from .claim_kit import FAILS, HOLDS, NOT_RUN, Claim, Verdict
from .claims_shear import (
    collapse_strains_vs_ratio,
    epsv_collapse_increases_with_bond,
    fabric_change,
    fabric_similar_unwetted,
    peak_strength_increases,
    post_wet_follows_reference,
    shear_stronger_with_bond,
)
from .claims_wetting import (
    bonding_stress,
    collapse_depends_on_p,
    collapse_increases_with_bond,
    converge_high_p,
    interior_maximum,
    max_near_yield,
    near_reference_curve,
    release_rate,
    yield_stress_increases,
)
from .records import Test

__all__ = ["EVALUATORS", "FAILS", "HOLDS", "NOT_RUN", "Claim", "Verdict", "evaluate", "interior_maximum", "load_claims"]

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
