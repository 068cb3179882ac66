"""Why a true value falls outside its interval: the standardised residuals of the lab values at the truth.

For a study directory of ``benchmarks/calibration_study.py`` (its ``--out``), the response surface is
fitted on every point run, as the calibration's last iteration does, and evaluated at the true
parameters; ``r = (y_lab - mu(truth)) / sd`` per compared value, with ``chi2 = sum r^2`` against the
number of values (about that many if the noise model holds), and ``r' C^-1 r`` with the noise model's
full covariance ``C`` (the same expectation, for Gaussian noise); the posterior on the surface of all runs
under the calibration's noise model and under the first one (independent Gaussians with the pooled
replicate variance), both sampled with the same seed. Also the mean absolute correlation
between the values' replicate deviations (the first noise model took them as independent). Usage::

    python benchmarks/calibration_diagnostic.py runs/calibration_study runs/calibration_study_1001
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
from calibration_study import PRIORS, TRUTH

from dem_lab.calibration import calibrate as cal
from dem_lab.calibration.replay import plan


def diagnose(study: Path) -> dict:
    out = study / "calibration"
    tests = plan(study / "synthetic_lab.csv")
    y, names = cal.lab_vector(tests)
    floor = np.array([cal.FLOOR[k] for _, _, k in names])
    us, ys = [], []
    for idir in sorted(out.glob("iter*")):
        for j, u in enumerate(json.loads((idir / "points.json").read_text())):
            us.append(u)
            ys.append(cal.point_observations(tests, idir / f"p{j}"))
    sur = cal.fit_surrogate(np.array(us), np.array(ys), floor)
    pri = cal.parse_priors(",".join(TRUTH), PRIORS)
    ut = np.array([[(TRUTH[p.name] - p.lo) / (p.hi - p.lo) for p in pri]])
    res = y - sur.predict(ut)[0]
    r = res / np.sqrt(sur.var)
    maha = float(res @ np.linalg.solve(sur.cov, res))   # r' C^-1 r with the correlated noise model
    dev = (np.array(ys) - np.array(ys).mean(axis=1, keepdims=True)).reshape(-1, len(y))
    corr = None   # of one value with itself: none
    if len(y) > 1:
        c = np.corrcoef(dev.T)
        corr = float(np.nanmean(np.abs(c[np.triu_indices_from(c, 1)])))
    # the first noise model on the same runs: independent Gaussians with the pooled replicate variance
    first = dataclasses.replace(sur, cov=np.diag(sur.s2_rep + sur.s2_fit + floor ** 2), nu=np.inf)
    posteriors = {name: {k: [round(v["mean"], 6)] + [round(c, 6) for c in v["ci95"]]
                         for k, v in cal.summary(pri, cal.sample_posterior(m, y, len(pri), seed=3))["params"].items()}
                  for name, m in (("noise_model", sur), ("first_noise_model", first))}
    return {"study": str(study), "chi2_at_truth": float((r ** 2).sum()), "mahalanobis2_at_truth": maha,
            "posterior_mean_ci95_on_all_runs": posteriors, "values": len(r),
            "residuals": [{"test_id": t, "row": row, "quantity": k, "r": round(float(v), 3)}
                          for (t, row, k), v in zip(names, r, strict=True)],
            "mean_abs_corr_of_replicate_deviations": corr}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("studies", nargs="+", type=Path)
    args = ap.parse_args(argv)
    print(json.dumps([diagnose(s) for s in args.studies], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
