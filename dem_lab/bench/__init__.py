"""Benchmarks: kernel throughput, batched runs, speed against error, env throughput (``dem-lab bench ...``).

Each sub-subcommand lives in its own module (``kernel``, ``batch``, ``speed_error``, ``env``) exposing
``add_arguments(parser)`` and ``main(args) -> int``; one whose module is not installed yet is
skipped, as ``dem_lab.cli`` does for subcommands.
"""

from __future__ import annotations

SUBCOMMANDS = {
    "kernel": "dem_lab.bench.kernel",
    "batch": "dem_lab.bench.batch",
    "speed-error": "dem_lab.bench.speed_error",
    "env": "dem_lab.bench.env",
}


def add_arguments(parser) -> None:
    from ..cli import add_module_subcommands

    add_module_subcommands(parser.add_subparsers(dest="bench_command", required=True), SUBCOMMANDS, "_bench_main")


def main(args) -> int:
    return int(args._bench_main(args) or 0)
