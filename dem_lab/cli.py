"""The ``dem-lab`` command line: each subcommand lives with the layer it drives.

``dem-lab bench ...`` (dem_lab.bench), ``dem-lab run / resume`` (dem_lab.paths),
``dem-lab report`` (dem_lab.reports), ``dem-lab specimen`` (dem_lab.specimen library),
``dem-lab export`` (dem_lab.export: VTK for ParaView), ``dem-lab replay / calibrate`` (dem_lab.calibration);
``dem-lab --version``.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from .bounds import InputError, os_error_text

# subcommand -> module that defines ``add_arguments(parser)`` and ``main(args) -> int``
SUBCOMMANDS = {
    "specimen": "dem_lab.specimen_cli",
    "bench": "dem_lab.bench",
    "run": "dem_lab.paths.cli_run",
    "resume": "dem_lab.paths.cli_resume",
    "report": "dem_lab.reports.cli",
    "export": "dem_lab.export",
    "replay": "dem_lab.calibration.cli_replay",
    "calibrate": "dem_lab.calibration.cli_calibrate",
}


def add_module_subcommands(sub, subcommands: dict, main_attr: str) -> None:
    """Add one subparser per ``name -> module``; each module defines ``add_arguments`` and ``main``.

    A module that is not installed (yet) is skipped; its ``main`` is stored as ``main_attr``.
    """
    for name, module in subcommands.items():
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise
            continue
        p = sub.add_parser(name, help=(mod.__doc__ or "").strip().splitlines()[0])
        mod.add_arguments(p)
        p.set_defaults(**{main_attr: mod.main})


def build_parser() -> argparse.ArgumentParser:
    from .provenance import source

    parser = argparse.ArgumentParser(prog="dem-lab", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=source(),
                        help="print the dem-lab version (and the git commit of a checkout) and exit")
    add_module_subcommands(parser.add_subparsers(dest="command", required=True), SUBCOMMANDS, "_main")
    return parser


def main(argv=None) -> int:
    """Exit codes (docs/limits.md): 0 done; 1 finished but incomplete (a test failed, a file could not be
    read); 2 bad input, a busy or unusable directory, or a file-system error, as one line naming the
    file, key or path and the value; 3 a worker process died; 130 interrupted; 141 stdout closed by its
    reader (a pipe into ``head``), quietly. A traceback is a bug."""
    args = build_parser().parse_args(argv)
    try:
        code = int(args._main(args) or 0)
        sys.stdout.flush()   # here, so that a reader gone before the last flush is handled below
        return code
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except InputError as exc:
        print(f"dem-lab {args.command}: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return closed_stdout()
    except OSError as exc:
        print(f"dem-lab {args.command}: {os_error_text(exc)}", file=sys.stderr)
        return 2


#: Exit status when the reader of stdout went away (``dem-lab run --check | head -1``): 128 + SIGPIPE,
#: the status of a program that the signal ends, as in a shell pipeline.
EXIT_BROKEN_PIPE = 141


def closed_stdout() -> int:
    """The reader of stdout has closed it: point stdout at /dev/null, so that the flush at exit does not
    fail again, and end quietly with :data:`EXIT_BROKEN_PIPE`."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
    return EXIT_BROKEN_PIPE


if __name__ == "__main__":
    sys.exit(main())
