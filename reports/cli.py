"""Write a comparison report (HTML, PNG, PDF, claims) from a programme's result files."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("directory", metavar="DIR", help="programme output directory (manifest.json + <test_id>.nc)")
    parser.add_argument("--lab", metavar="FILE", action="extend", nargs="+", default=[],
                        help="laboratory CSV to overlay and score (schema: docs/lab_csv.md); repeatable")
    parser.add_argument("--out", metavar="DIR", default=None, help="report directory (default DIR/report)")


def main(args: argparse.Namespace) -> int:
    """Exit 0: report written from every file; 1: written, but a file could not be read (named on
    stderr); 2: nothing to report (no readable result file and no lab file), a bad lab CSV or an
    unusable directory."""
    from .labdata import LabDataError
    from .load import load_programme
    from .report import build_report

    directory = Path(args.directory)
    if not directory.is_dir():
        print(f"dem-lab report: {directory}: not a directory", file=sys.stderr)
        return 2
    prog = load_programme(directory)
    for problem in prog.unreadable:
        print(f"dem-lab report: {directory / problem}", file=sys.stderr)
    if not prog.tests and not args.lab:
        print(f"dem-lab report: {directory}: nothing to report: no readable result file (*.nc) and no --lab file",
              file=sys.stderr)
        return 2
    try:
        page = build_report(directory, args.lab, args.out, programme=prog)
    except LabDataError as exc:
        print(f"dem-lab report: {exc}", file=sys.stderr)
        return 2
    print(page)
    return 1 if prog.unreadable else 0
