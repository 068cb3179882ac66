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
    from .labdata import LabDataError
    from .report import build_report

    if not Path(args.directory).is_dir():
        print(f"dem-lab report: {args.directory}: not a directory", file=sys.stderr)
        return 2
    try:
        page = build_report(args.directory, args.lab, args.out)
    except (LabDataError, OSError) as exc:
        print(f"dem-lab report: {exc}", file=sys.stderr)
        return 2
    print(page)
    return 0
