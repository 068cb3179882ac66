"""Identifiability study of ``dem-lab calibrate`` (docs/calibration.md, "The measured study").

A SYNTHETIC lab file is made by dem-lab itself (``dem_lab.calibration.synthetic``) from the path
template ``benchmarks/calibration_template.csv`` - one isotropic test wetted in two steps at 100 kPa and
one constant-p shear test wetted at a stress ratio of 1.5 - at known parameters on a specimen seed
(``--synthetic-seed``, default 1000) that the calibration does not use (its design points run on
specimen seeds 0 .. 2 x points - 1, each point on two of its own; the study refuses an overlap). ``b``
of the suction hyperbola and the particle friction are then calibrated from wide priors, and the result
says whether each true value lies in its 95 % interval. Usage (run it under ``nice`` on a shared machine)::

    python benchmarks/calibration_study.py --out runs/calibration_study --runs 96 --workers 2

The summary goes to ``benchmarks/results/calibration_study.json`` (``--json``); the calibration's
report is ``OUT/calibration/calibration.md``. Re-running with the same ``--out`` continues it.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from dem_lab.bench.machine import machine_info
from dem_lab.calibration.calibrate import calibrate, point_seed
from dem_lab.calibration.replay import plan
from dem_lab.calibration.report import write_calibration_report
from dem_lab.calibration.synthetic import synthesize

HERE = Path(__file__).resolve().parent
TRUTH = {"b": 0.01, "friction": 20.0}            # 1/kPa, deg
PRIORS = ["b=0.002:0.03", "friction=8:30"]       # wide: asymptote 1/b from 33 to 500 kPa
REPLICATES = 2                                   # per design point, each on specimens of its own


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/calibration_study"))
    ap.add_argument("--runs", type=int, default=96)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--template", type=Path, default=HERE / "calibration_template.csv",
                    help="path template of the synthetic tests (a lab CSV; docs/lab_csv.md)")
    ap.add_argument("--synthetic-seed", type=int, default=1000,
                    help="specimen seed of the synthetic lab tests (outside the calibration's seeds)")
    ap.add_argument("--json", type=Path, default=HERE / "results" / "calibration_study.json")
    args = ap.parse_args(argv)
    points = args.runs // (args.iterations * len(plan(args.template)) * REPLICATES) * args.iterations
    lo, hi = 0, point_seed(0, REPLICATES, points) - 1
    if lo <= args.synthetic_seed <= hi:
        raise SystemExit(f"--synthetic-seed {args.synthetic_seed} is among the calibration's specimen seeds {lo}-{hi}")
    machine = machine_info()
    t0 = time.perf_counter()
    lab = args.out / "synthetic_lab.csv"
    if not lab.exists():
        synthesize(args.template, lab, args.out / "synthetic", TRUTH, seed=args.synthetic_seed,
                   n=args.n, workers=args.workers)
    t1 = time.perf_counter()
    res = calibrate(lab, args.out / "calibration", "b,friction", PRIORS, runs=args.runs, iterations=args.iterations,
                    replicates=REPLICATES, workers=args.workers, n=args.n)
    assert res["specimen_seeds"] == [lo, hi], res["specimen_seeds"]
    t2 = time.perf_counter()
    write_calibration_report(res, lab, args.out / "calibration", t2 - t1)
    inside = {k: res["params"][k]["ci95"][0] <= v <= res["params"][k]["ci95"][1] for k, v in TRUTH.items()}
    width = {k: (res["params"][k]["ci95"][1] - res["params"][k]["ci95"][0]) / (hi - lo)
             for k, (lo, hi) in zip(TRUTH, [tuple(map(float, p.split("=")[1].split(":"))) for p in PRIORS],
                                    strict=True)}
    summary = {"truth": TRUTH, "priors": PRIORS, "synthetic_seed": args.synthetic_seed, "truth_inside_95": inside,
               "calibration_specimen_seeds": [lo, hi],
               "interval_over_prior_width": width,
               "noise_model": res["noise_model"], "posterior": res["params"], "correlation": res["correlation"],
               "rmse": res["rmse"],
               "dem_runs": res["dem_runs"], "points": res["points"], "failed_points": res["failed_points"],
               "synthetic_seconds": t1 - t0, "calibration_seconds": t2 - t1, "workers": args.workers,
               "n": args.n, "machine_start": machine, "load_average_end": list(os.getloadavg()),
               "note": "wall times of this session; a resumed study counts only its own session"}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    print(json.dumps({k: summary[k] for k in ("truth_inside_95", "interval_over_prior_width", "dem_runs",
                                              "calibration_seconds")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
