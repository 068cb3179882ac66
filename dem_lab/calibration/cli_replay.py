"""Replay a lab CSV in the virtual cell: one DEM test per lab test, on the test's own path.

``dem-lab replay LAB.csv --out DIR [--replicates K] [--n N] [--workers N] [--dask ADDRESS]``: each lab
test (docs/lab_csv.md) becomes a programme test (``DIR/replay.toml``) run by the programme runner, then
``DIR/replay_report.md`` overlays every DEM test on its lab test. Running it again on the same DIR
continues an interrupted replay. A CSV the cell cannot replay exits 2 naming file, row and reason.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dem_lab.paths.cli_run import add_common, check_workers, finish, run_or_exit

REPLICATE_SEEDS = "specimen seed of the first replicate (default 0; replicate r uses seed + r)"


def add_settings(parser: argparse.ArgumentParser, replicates: int, seed_help: str = REPLICATE_SEEDS) -> None:
    """Options shared by ``replay`` and ``calibrate``: the cell the lab tests are replayed in."""
    from .replay import DEFAULTS

    parser.add_argument("csv", metavar="LAB.csv", help="lab tests (docs/lab_csv.md)")
    parser.add_argument("--out", metavar="DIR", required=True, help="output directory")
    parser.add_argument("--replicates", type=int, default=replicates, metavar="K",
                        help=f"DEM specimens per lab test (default {replicates}): their spread is the "
                             "specimen-to-specimen scatter")
    parser.add_argument("--n", type=int, default=DEFAULTS["n"], help=f"discs per specimen (default {DEFAULTS['n']})")
    parser.add_argument("--seed", type=int, default=DEFAULTS["seed"], help=seed_help)
    parser.add_argument("--boundary", choices=("periodic", "walls"), default=DEFAULTS["boundary"],
                        help="periodic cell (default, docs/physics.md) or the seed's servo walls")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_settings(parser, replicates=3)
    add_common(parser)


def settings(args) -> dict:
    return {"n": args.n, "seed": args.seed, "boundary": args.boundary, "replicates": args.replicates}


def main(args: argparse.Namespace) -> int:
    from .replay import plan, replay
    from .report import write_replay_report

    problem = check_workers(args)
    if problem:
        print(f"dem-lab replay: {problem}", file=sys.stderr)
        return 2
    out = Path(args.out)
    plan(args.csv)   # refuse a CSV the cell cannot replay before anything is written
    result = run_or_exit("replay", out, lambda: replay(args.csv, out, args.workers, args.dask, args.progress,
                                                        command=" ".join(sys.argv), **settings(args)))
    if isinstance(result, int):
        return result
    tests, manifest = result
    code = finish(manifest, args)
    if code == 0:
        print(write_replay_report(tests, out, Path(args.csv).name, tests[0].lab.synthetic))
    return code
