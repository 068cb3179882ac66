"""Continue an interrupted programme run: done tests are skipped, the others go on from their checkpoints.

``dem-lab resume DIR [--workers N] [--dask ADDRESS] [--report] [--retry-failed]``

The programme is read from ``DIR/manifest.json`` (the text it was started with), at its scale.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .cli_run import add_common, check_workers, finish, run_or_exit


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("directory", metavar="DIR", help="output directory of 'dem-lab run' (with manifest.json)")
    parser.add_argument("--retry-failed", action="store_true", help="run failed tests again (from their last "
                        "closed stage, or from the start when the checkpoint is mid-stage)")
    add_common(parser)


def main(args: argparse.Namespace) -> int:
    from .runner import resume_programme

    out = Path(args.directory)
    if not (out / "manifest.json").exists():
        print(f"dem-lab resume: {out}: no manifest.json (not a 'dem-lab run' output directory)", file=sys.stderr)
        return 2
    problem = check_workers(args)
    if problem:
        print(f"dem-lab resume: {problem}", file=sys.stderr)
        return 2
    manifest = run_or_exit("resume", out, lambda: resume_programme(out, args.workers, args.dask, args.progress,
                                                                  args.retry_failed, command=" ".join(sys.argv)))
    return manifest if isinstance(manifest, int) else finish(manifest, args)
