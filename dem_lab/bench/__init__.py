"""Benchmarks: kernel throughput, batched runs, speed against error (``dem-lab bench ...``).

Each sub-subcommand lives in its own module (``kernel``, ``batch``, ``speed_error``) exposing
``add_arguments(parser)`` and ``main(args) -> int``; one whose module is not installed yet is
skipped, as ``dem_lab.cli`` does for subcommands.
"""

from __future__ import annotations

import importlib

SUBCOMMANDS = {
    "kernel": "dem_lab.bench.kernel",
    "batch": "dem_lab.bench.batch",
    "speed-error": "dem_lab.bench.speed_error",
}


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="bench_command", required=True)
    for name, module in SUBCOMMANDS.items():
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            continue
        p = sub.add_parser(name, help=(mod.__doc__ or "").strip().splitlines()[0])
        mod.add_arguments(p)
        p.set_defaults(_bench_main=mod.main)


def main(args) -> int:
    return int(args._bench_main(args) or 0)
