"""Run a test programme (TOML): one netCDF result per test, a manifest, optionally the report.

``dem-lab run PROGRAMME [--out DIR] [--scale quick|paper] [--workers N] [--dask ADDRESS] [--report]``

PROGRAMME is a file, or the name of a shipped programme (``quick``, ``fig6a``, ``fig6b_7``,
``fig8``, ``fig9``, ``fig10``). The whole file is checked (both scales) before anything runs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dem_lab.bounds import InputError, os_error_text

from .schema import SCALES

HERE = Path(__file__).resolve().parent


def shipped() -> dict[str, Path]:
    """Programme files shipped with dem-lab: ``quick`` and ``programmes/*.toml``, by name."""
    files = {"quick": HERE / "quick.toml"}
    files.update({f.stem: f for f in sorted((HERE / "programmes").glob("*.toml"))})
    return files


def resolve(name: str) -> Path:
    p = Path(name)
    if p.exists() or p.suffix == ".toml" or name not in shipped():
        return p
    return shipped()[name]


def add_common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="tests run in parallel on a local process pool (default: one per CPU; "
                             "1 runs them in this process)")
    parser.add_argument("--dask", metavar="ADDRESS", default=None,
                        help="run the tests on a Dask distributed scheduler at ADDRESS ('local': a LocalCluster "
                             "of --workers processes); needs dem-lab[cluster] and DIR on a shared file system")
    parser.add_argument("--report", action="store_true", help="write the comparison report (dem-lab report DIR)")
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                        help="progress bars (default: when stderr is a terminal)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("programme", metavar="PROGRAMME", help="programme file (TOML, docs/programmes.md) or "
                        f"shipped name ({', '.join(shipped())})")
    parser.add_argument("--out", metavar="DIR", default=None, help="output directory (default runs/NAME-SCALE)")
    parser.add_argument("--scale", choices=SCALES, default="quick",
                        help="quick: a few hundred discs, Fidelity.quick(); paper: 5443 discs, Fidelity.paper()")
    parser.add_argument("--check", action="store_true", help="only check the file (both scales) and list its tests")
    add_common(parser)


def finish(manifest, args) -> int:
    """Summary line, the report if asked, exit code (1 if a test failed or is not done)."""
    status = [t["status"] for t in manifest.tests.values()]
    counts = {s: status.count(s) for s in ("done", "failed", "pending", "running") if status.count(s)}
    print(f"{manifest.directory}: " + ", ".join(f"{n} {s}" for s, n in counts.items()), file=sys.stderr)
    for tid, t in manifest.tests.items():
        if t["status"] == "failed":
            print(f"  failed {tid}: {t.get('error', '')}", file=sys.stderr)
    if args.report:
        from dem_lab.reports import build_report
        print(build_report(manifest.directory))
    return 0 if counts.get("done", 0) == len(status) else 1


def check_workers(args) -> str | None:
    if args.workers is not None and args.workers < 1:
        return f"--workers {args.workers}: must be >= 1"
    if args.dask is not None:
        return dask_address_problem(args.dask)
    return None


def dask_address_problem(address: str) -> str | None:
    """Why ``address`` is not a Dask scheduler address (``SCHEME://HOST:PORT``, ``HOST:PORT`` or
    ``local``), else None; checked from its text only, before any connection is tried."""
    show = f"--dask {address!r}"
    form = "give SCHEME://HOST:PORT (e.g. tcp://10.0.0.5:8786), HOST:PORT or 'local'"
    if not address.strip() or address != address.strip() or any(c.isspace() for c in address):
        return f"{show}: not a Dask scheduler address (empty or with spaces); {form}"
    try:
        from distributed.comm import parse_address, registry
    except ImportError:
        return "--dask needs Dask distributed: pip install 'dem-lab[cluster]'"
    if address == "local":
        return None
    scheme, loc = parse_address(address, strict=False)
    if scheme not in registry.backends:
        return f"{show}: unknown address scheme {scheme!r} (known: {', '.join(sorted(registry.backends))}); {form}"
    if scheme == "inproc":
        return None
    host, _, port = loc.rpartition(":")
    if not host.strip("[]") or not port.isdigit() or not 0 < int(port) < 65536:
        return f"{show}: not a Dask scheduler address (a host and a port in [1, 65535] are needed); {form}"
    return None


def run_or_exit(name: str, out: Path, call) -> int | object:
    """``call()`` with the command's user errors as one line on stderr and an exit code: 2 for input,
    directory and file-system errors, 3 when a worker process died; Ctrl-C / SIGTERM are re-raised (130)."""
    from .runner import WorkersLost

    try:
        return call()
    except InputError as exc:
        print(f"dem-lab {name}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        hint = (f"; finished tests are kept; once the directory is usable, continue with: dem-lab resume {out}"
                if (out / "manifest.json").exists() else "")
        print(f"dem-lab {name}: {os_error_text(exc)}{hint}", file=sys.stderr)
        return 2
    except WorkersLost as exc:
        print(f"dem-lab {name}: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"dem-lab {name}: interrupted; finished tests and checkpoints are in {out}; continue with: "
              f"dem-lab resume {out}", file=sys.stderr)
        raise


def main(args: argparse.Namespace) -> int:
    from .programme import load_programme, validate_file
    from .runner import run_programme
    from .schema import ProgrammeError

    path = resolve(args.programme)
    try:
        progs = validate_file(path)
    except ProgrammeError as exc:
        print(f"dem-lab run: the programme is not valid:\n{exc}", file=sys.stderr)
        return 2
    prog = progs[args.scale]
    if args.check:
        for s, p in progs.items():
            print(f"{path}: scale {s}: {len(p.tests)} tests, {p.specimen['n']} discs, "
                  f"{sum(len(t.stages) for t in p.tests)} stages")
        for t in prog.tests:
            print(f"  {t.test_id}: figures {t.attrs['figures']}, {t.attrs['path']}, "
                  + " -> ".join(s.label for s in t.stages))
        return 0
    problem = check_workers(args) or (f"--out {args.out!r}: an empty directory name; give a directory or leave "
                                      "--out out for runs/NAME-SCALE" if args.out is not None and not args.out.strip()
                                      else None)
    if problem:
        print(f"dem-lab run: {problem}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out is not None else Path("runs") / f"{prog.name}-{args.scale}"
    manifest = run_or_exit("run", out, lambda: run_programme(load_programme(path, args.scale), out, args.workers,
                                                            args.dask, args.progress, command=" ".join(sys.argv)))
    return manifest if isinstance(manifest, int) else finish(manifest, args)
