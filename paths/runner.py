"""Run a programme's tests: serially, on a local process pool, or on a Dask cluster.

This module schedules a run (:func:`run_programme`, :func:`resume_programme`, :func:`execute`); its
other jobs each have their room: one test (``paths.execution``: cell, stages, checkpoint, result
file), the backends (``paths.backends``: process pool, Dask, tests in flight), process hygiene
(``paths.hygiene``: signals, the parent-death link) and progress bars (``paths.progress``). Their
public names stay importable from here.

Each test is independent (its own specimen from the library, its own cell) and is a pure
function of its task, so the three ways of running give identical result files. A test
checkpoints through ``TriaxialCell(autosave=...)`` into ``DIR/checkpoints/<test_id>.nc`` after
every stage (the cell autosaves after each, ``set_suction`` and ``set_adhesion`` included);
``TriaxialCell.restore`` continues bit-identically, so an interrupted programme resumed with
``dem-lab resume DIR`` gives the same files as an uninterrupted one. A checkpoint that does not
end on a closed stage (written by a failing stage) is discarded and the test restarts.

Finished tests are written atomically to ``DIR/<test_id>.nc`` (temporary file, then
``os.replace``, ``dem_lab.cell.persistence.write_atomic``); the manifest (``paths.manifest``) is
written by the scheduling process only, which holds the directory's lock (``paths.lock``) while it
runs.

Checkpoints (docs/programmes.md): a test's checkpoint lives while the test is not done - kept when
it fails or the run is interrupted, so that ``resume`` continues it - and is removed once its result
file is written; ``DIR/checkpoints`` itself is removed when it is left empty, so after a run in
which every test finished there is none.

Ctrl-C or SIGTERM asks the run to stop: the signal handler only records the request, and the
scheduler acts on it at the next safe point (between two DEM step calls of a serial test, or
within a quarter second in the pool's scheduling loop), never inside a file write, so no lock of
the netCDF library is left held and no write is cut in half. It then stops the workers, marks the
running tests ``pending`` and leaves every finished file and checkpoint on disk. A second signal
stops at once.

Worker processes load the Numba kernels from the on-disk cache, which the scheduling process
warms once before the pool starts (each process compiling the kernels anew would cost more than
a small test); they ignore SIGINT (the scheduler stops them) and die with the scheduling process
however it ends: a parent-death signal (Linux) and a watchdog thread on the parent's pid.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from dem_lab.bounds import InputError

from .backends import WorkersLost, _record, _run_dask, _run_pool, _schedule, _set_quietly, _unfinished
from .execution import BOND_STAGES, CHECKPOINTS, _open_cell, result_attrs, run_stage, run_test, specimen_recipe, warm_up
from .hygiene import Interrupted, StopRequest, die_with_parent, stop_on_signals
from .lock import locked
from .manifest import Manifest, now
from .programme import Programme
from .progress import Progress

# the run's parts, importable from here as before: execution (one test), backends (pool, Dask),
# hygiene (signals, parent-death link), progress
__all__ = ["BOND_STAGES", "CHECKPOINTS", "Interrupted", "Progress", "RunExists", "SpecimenError", "StopRequest",
           "WorkersLost", "_open_cell", "_record", "_schedule", "_set_quietly", "_unfinished", "die_with_parent",
           "execute", "result_attrs", "resume_programme", "run_programme", "run_stage", "run_test",
           "specimen_recipe", "stop_on_signals", "warm_up"]


class RunExists(InputError):
    """``dem-lab run`` into a directory that holds a programme run already."""


class SpecimenError(InputError):
    """The specimen library could not generate a programme's specimen."""


def run_programme(prog: Programme, out, workers: int | None = 1, dask=None, progress: bool | None = None,
                  command: str = "") -> Manifest:
    """Start ``prog`` in a new output directory ``out`` (refused if it holds a run already, or if another
    process holds its lock)."""
    out = _directory(out)
    with locked(out):
        if (out / "manifest.json").exists():
            raise RunExists(f"{out} already holds a programme run (manifest.json); continue it with "
                            f"'dem-lab resume {out}' or choose another --out")
        manifest = Manifest.create(out, prog)
        return execute(manifest, prog, workers, dask, progress, command=command)


def resume_programme(out, workers: int | None = 1, dask=None, progress: bool | None = None, retry_failed: bool = False,
                     command: str = "") -> Manifest:
    """Continue the run in ``out``: done tests are skipped, the others continue from their checkpoint.
    Refused while another process holds the directory's lock, and for a manifest whose programme
    text does not match its SHA-256 (``Manifest.programme``)."""
    out = _directory(out)
    if not (out / "manifest.json").exists():
        Manifest.load(out)   # raises the ManifestError that names the missing file
    with locked(out):
        manifest = Manifest.load(out)
        return execute(manifest, manifest.programme(), workers, dask, progress, retry_failed, command)


def _directory(out) -> Path:
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a directory")
    return out


def execute(manifest: Manifest, prog: Programme, workers: int | None = 1, dask=None, progress: bool | None = None,
            retry_failed: bool = False, command: str = "") -> Manifest:
    """Run the tests of ``prog`` that are not done. ``workers``: tests at a time (None: one per CPU,
    or with Dask the cluster's threads); one runs them in this process. SIGINT and SIGTERM stop the
    run at the next safe point (module docstring) with :class:`Interrupted`."""
    out = manifest.directory
    with stop_on_signals() as stop:
        for tmp in [*out.glob("*.tmp"), *(out / CHECKPOINTS).glob("*.tmp")]:
            tmp.unlink(missing_ok=True)
        todo = []
        for t in prog.tests:
            entry = manifest.tests[t.test_id]
            if entry["status"] == "done" and (out / entry["file"]).exists():
                continue
            if entry["status"] == "failed" and not retry_failed:
                continue
            if entry["status"] != "pending":
                manifest.set(t.test_id, "pending")
            todo.append(t)
        if dask is None:
            workers = max(min(workers or os.cpu_count() or 1, len(todo)), 1)
        manifest.start_run(command, workers, None if dask is None else str(dask))
        if not todo:
            _tidy_checkpoints(out)
            return manifest
        _prepare_specimens(prog, todo, stop.check)
        show = sys.stderr.isatty() if progress is None else bool(progress)
        bars = Progress(len(prog.tests), len(prog.tests) - len(todo), show)
        try:
            if dask is not None:
                _run_dask(manifest, prog, todo, dask, workers, bars, stop.check)
            elif workers > 1:
                _run_pool(manifest, prog, todo, workers, bars, stop.check)
            else:
                _run_serial(manifest, prog, todo, bars, stop.check)
        finally:
            bars.close()
            _tidy_checkpoints(out)
    return manifest


def _run_serial(manifest, prog, todo, bars, check) -> None:
    for t in todo:
        check()
        since = time.time()
        manifest.set(t.test_id, "running", started=now())
        try:
            result = run_test(prog.task(t, manifest.directory), bars.handle, check)
        except BaseException:
            _unfinished(manifest, t.test_id, since, "interrupted; continue with dem-lab resume")
            raise
        _record(manifest, bars, result)


def _tidy_checkpoints(out: Path) -> None:
    """Remove ``out/checkpoints`` when no checkpoint is left in it (module docstring)."""
    try:
        (out / CHECKPOINTS).rmdir()
    except OSError:   # absent, or holds the checkpoints of tests that are not done
        pass


def _prepare_specimens(prog: Programme, tests, check) -> None:
    """Generate each specimen once, here, so workers only read the library."""
    from dem_lab.specimen import Specimen
    n, e0 = prog.specimen["n"], prog.specimen["e0"]
    for seed in sorted({t.seed for t in tests}):
        check()
        try:
            Specimen.paper(**specimen_recipe(prog.specimen, seed))
        except RuntimeError as exc:   # the relaxation did not converge for this draw
            raise SpecimenError(f"specimen n = {n}, seed = {seed}, e0 = {e0:g}: {exc}; choose another seed "
                                "(test seed or [specimen] seed) or more discs") from exc

