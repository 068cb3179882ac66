"""Calibrate model parameters to a lab CSV: Bayesian, on replayed DEM tests, with uncertainty.

``dem-lab calibrate LAB.csv --params b,friction [--prior b=0.002:0.03] --out DIR [--runs 96]
[--iterations 3] [--replicates 2] [--workers N] [--dask ADDRESS]``: replays the CSV's tests
(``dem-lab replay``) at points in the parameters' prior box, iteration by iteration, and writes the
posterior (mean, 95 % interval, correlation), the best-fit curves with their band against the lab
curves, the RMSE per quantity, the number of DEM runs and the wall time (``DIR/calibration.md``,
``DIR/posterior.json``; docs/calibration.md). Run again on the same DIR it continues where it stopped.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from dem_lab.paths.cli_run import check_workers

from .cli_replay import add_settings


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .calibrate import PARAMS

    add_settings(parser, replicates=2,
                 seed_help="base specimen seed (default 0): design point i (over all iterations) runs its K "
                           "replicates on seeds seed + K i .. seed + K i + K - 1; keep the lab file's seeds out")
    parser.add_argument("--params", default="b,friction",
                        help=f"parameters to fit, comma separated, from {', '.join(PARAMS)} (default b,friction)")
    parser.add_argument("--prior", action="append", metavar="NAME=LO:HI", default=None,
                        help="uniform prior range of a parameter (repeatable); defaults: "
                             + ", ".join(f"{k} {v[3][0]:g}:{v[3][1]:g} {v[2]}" for k, v in PARAMS.items()))
    parser.add_argument("--runs", type=int, default=96, help="DEM run budget (tests x replicates x points; default 96)")
    parser.add_argument("--iterations", type=int, default=3, help="iterations of the filter (default 3)")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="DEM runs in parallel on a local process pool (default: one per CPU; 1: serial)")
    parser.add_argument("--dask", metavar="ADDRESS", default=None,
                        help="run the DEM runs on a Dask distributed scheduler at ADDRESS ('local': a LocalCluster "
                             "of --workers processes; dem-lab[cluster]; DIR on a shared file system)")


def main(args: argparse.Namespace) -> int:
    import os

    from .calibrate import TooFewPoints, calibrate
    from .report import write_calibration_report

    problem = check_workers(args)
    if problem:
        print(f"dem-lab calibrate: {problem}", file=sys.stderr)
        return 2
    workers = args.workers or os.cpu_count() or 1
    t0 = time.perf_counter()
    try:
        result = calibrate(args.csv, args.out, args.params, args.prior, args.runs, args.iterations,
                           args.replicates, workers, args.dask, n=args.n, boundary=args.boundary,
                           specimen_seed=args.seed)
    except TooFewPoints as exc:
        print(f"dem-lab calibrate: {exc}", file=sys.stderr)
        return 1
    print(write_calibration_report(result, Path(args.csv), Path(args.out), time.perf_counter() - t0))
    return 0
