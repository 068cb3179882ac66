"""Run a programme's tests: serially, on a local process pool, or on a Dask cluster.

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

import concurrent.futures as cf
import contextlib
import ctypes
import json
import math
import multiprocessing as mp
import os
import queue as queue_mod
import signal
import sys
import threading
import time
import traceback
import uuid
from collections import deque
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

from dem_lab.bounds import InputError
from dem_lab.cell import stages

from .lock import locked
from .manifest import Manifest, now
from .programme import Programme

CHECKPOINTS = "checkpoints"
BOND_STAGES = stages.BOND_STAGES   # stages of TriaxialCell that set the bond


class WorkersLost(RuntimeError):
    """The process pool broke (a worker was killed); the run is resumable."""


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM asked the run to stop; raised at a safe point (module docstring)."""


class RunExists(InputError):
    """``dem-lab run`` into a directory that holds a programme run already."""


class SpecimenError(InputError):
    """The specimen library could not generate a programme's specimen."""


class StopRequest:
    """Signal handler that records a stop request; :meth:`check` raises :class:`Interrupted` at a safe point.

    A second signal raises ``KeyboardInterrupt`` at once, wherever the program is.
    """

    def __init__(self):
        self.signum = None

    def __call__(self, signum, frame):
        if self.signum is not None:
            raise KeyboardInterrupt(f"{signal.Signals(signum).name} again: stopping at once")
        self.signum = signum

    def check(self) -> None:
        if self.signum is not None:
            raise Interrupted(signal.Signals(self.signum).name)


@contextlib.contextmanager
def stop_on_signals():
    """A :class:`StopRequest` installed for SIGINT and SIGTERM (main thread only) for the ``with`` block."""
    stop = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    old = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def run_stage(cell, kind: str, kwargs: dict, check=None):
    """Run one stage of ``cell`` through its step requests (``TriaxialCell.stage_steps``) with the
    cell's stage driver (``dem_lab.cell.batch.drive``), calling ``check()`` before each DEM step
    call: a stop request ends the stage there, between two calls."""
    from dem_lab.cell.batch import drive

    return drive(cell, cell.stage_steps(kind, **kwargs), check)


# ============================================================================ one test (worker side)
def run_test(task: dict, emit=None, check=None) -> dict:
    """Run (or continue from its checkpoint) one test; returns a summary, never raises for a
    failing test (``status`` is ``done`` or ``failed`` with the error). ``emit`` receives
    progress messages ``("start", id, first_stage, n)``, ``("stage", id, k, n, label)``;
    ``check()`` is called between DEM step calls (:func:`run_stage`) and may raise to stop."""
    from dem_lab.cell.persistence import saved_dataset, write_atomic

    emit = emit or (lambda msg: None)
    tid, stages = task["test_id"], task["stages"]
    out = Path(task["out"])
    ckpt = out / CHECKPOINTS / f"{tid}.nc"
    t0, start, k = time.perf_counter(), 0, 0
    try:
        cell, start = _open_cell(task, ckpt)
        emit(("start", tid, start, len(stages)))
        for k in range(start, len(stages)):
            kind, kwargs, label = stages[k]
            emit(("stage", tid, k, len(stages), label))
            run_stage(cell, kind, kwargs, check)
            if cell.stage_index != k:
                raise RuntimeError(f"the cell counted stage {cell.stage_index} where the programme is at stage {k}")
        k = len(stages)
        ds = saved_dataset(cell)   # the result holds the full state: any result file restarts
        ds.attrs.update(result_attrs(ds, task))
        write_atomic(ds, out / f"{tid}.nc")
        ckpt.unlink(missing_ok=True)
        return {"test_id": tid, "status": "done", "stages_done": k, "resumed_from": start,
                "seconds": time.perf_counter() - t0, "steps": int(ds["step"].values[-1])}
    except Exception as exc:  # noqa: BLE001 - a failing test is recorded, the programme goes on
        return {"test_id": tid, "status": "failed", "stages_done": k, "resumed_from": start,
                "seconds": time.perf_counter() - t0,
                "error": f"stage {k} ({stages[k][2] if k < len(stages) else 'writing results'}): "
                         f"{type(exc).__name__}: {exc}",
                "traceback": traceback.format_exc(limit=-6)}


def _open_cell(task: dict, ckpt: Path):
    """The test's cell: restored from a checkpoint that closes a stage of this test, else new."""
    from dem_lab.cell import Fidelity, SuctionModel, TriaxialCell
    from dem_lab.core import Material
    from dem_lab.specimen import Specimen

    kinds = [s[0] for s in task["stages"]]
    if ckpt.exists():
        try:
            cell = TriaxialCell.restore(ckpt, autosave=ckpt, progress=False)
            ds = cell.results
            last = int(cell.stage_index)
            closed = ds.sizes["record"] > 0 and int(ds["end_of_stage"].values[-1]) == 1 \
                and int(ds["stage_index"].values[-1]) == last
            ran = [str(ds["stage"].values[ds["stage_index"].values == i][0]) for i in range(last + 1)]
            if closed and last < len(kinds) and ran == kinds[: last + 1]:
                return cell, last + 1
        except Exception:  # noqa: BLE001 - an unreadable checkpoint only costs a restart
            pass
        ckpt.unlink(missing_ok=True)
    sp = task["specimen"]
    spec = Specimen.paper(**specimen_recipe(sp, sp["seed"]))
    sm = task["suction_model"]
    cell = TriaxialCell(spec, Material(**task["material"]), Fidelity(**task["fidelity"]),
                        SuctionModel(sm["a"], sm["b"]), task["track_void_ratio"], autosave=ckpt, progress=False,
                        stage_duration=task.get("stage_duration"))
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    return cell, 0


def result_attrs(ds, task: dict) -> dict:
    """The attrs a programme adds to a result file (docs/results.md): test_id, programme, scale,
    figures, path, initial_P_s (N), wet_p (kPa) or wet_stress_ratio; measured when the programme
    could not know them (suction mode, wetting after a shear stage)."""
    a = task["attrs"]
    stage = ds["stage"].values.astype(str)
    out = {"test_id": task["test_id"], "programme": task["programme"], "programme_file": task["programme_file"],
           "scale": task["scale"], "figures": a["figures"], "path": a["path"],
           "test_json": task["test_json"], "sweep_json": json.dumps(task["sweep"]),
           "title": f"dem-lab programme {task['programme']}, test {task['test_id']}",
           "history": f"{now()} dem-lab run {task['programme_file']} --scale {task['scale']}: test "
                      f"{task['test_id']}\n{ds.attrs.get('history', '')}".rstrip()}
    if a.get("description"):
        out["description"] = a["description"]
    for key in ("replicate", "replicates", "replicate_of"):
        if key in a:
            out[key] = a[key]
    out["stage_control"] = "equilibrium" if a.get("stage_duration", "equilibrium") == "equilibrium" \
        else f"duration {a['stage_duration']:g} s"
    initial = a.get("initial_P_s")
    if initial is None:
        bonded = np.flatnonzero(np.isin(stage, BOND_STAGES))
        initial = float(ds["P_s"].values[bonded[0]]) if bonded.size else 0.0
    out["initial_P_s"] = float(initial)
    wet = np.flatnonzero(stage == "wet")
    if wet.size:
        before = max(int(wet[0]) - 1, 0)
        if a["path"] == "isotropic":
            out["wet_p"] = float(a["wet_p"] if a.get("wet_p") is not None else ds["p"].values[before])
        else:
            r = a.get("wet_stress_ratio")
            out["wet_stress_ratio"] = float(r if r is not None else ds["stress_ratio"].values[before])
    return out


def specimen_recipe(sp: dict, seed: int) -> dict:
    """The ``Specimen.paper`` arguments of a programme's specimen dict ``sp`` for ``seed``."""
    out = {"n": sp["n"], "seed": seed, "e0": sp["e0"], "boundary": sp.get("boundary", "walls")}
    out.update({k: sp[k] for k in ("preparation", "compaction_friction_deg", "compaction_P_s") if k in sp})
    return out


def warm_up(check=None, boundary: str = "walls") -> None:
    """Compile (or load from the on-disk cache) every kernel the stages use, on an 80-disc cell of
    ``boundary``."""
    from dem_lab.cell import Fidelity, TriaxialCell
    from dem_lab.specimen import Specimen

    cell = TriaxialCell(Specimen.generate(n=80, seed=0, boundary=boundary),
                        fidelity=Fidelity.quick(max_stage_steps=20_000), progress=False)
    try:
        for kind, kwargs in (("set_suction", {"suction": 50.0}), ("compress", {"p": 20.0}),
                             ("hold", {"stress_ratio": 1.2, "path": "constant_p"}), ("wet", {"increments": 1}),
                             ("shear", {"path": "constant_p", "axial_strain": 0.001})):
            run_stage(cell, kind, kwargs, check)
    except Exception:  # noqa: BLE001 - only the compilation matters here
        pass


# ============================================================================ worker entry points
_QUEUE = None


_PR_SET_PDEATHSIG = 1   # linux/prctl.h


def _init_worker(q, parent: int) -> None:
    global _QUEUE
    _QUEUE = q
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the scheduler stops the pool on Ctrl-C
    die_with_parent(parent)
    _thread_progress_lock()


def _thread_progress_lock() -> None:
    """Give tqdm a thread lock in a pool worker. Its default lock holds a multiprocessing RLock, a POSIX
    named semaphore that a worker stopped by the scheduler (SIGTERM, SIGKILL) never unlinks, so the
    resource tracker warned of a leaked semaphore after every interrupted run. A worker's progress bars
    are its own (they report through the queue): a thread lock is enough."""
    from tqdm import tqdm
    tqdm.set_lock(threading.RLock())


def die_with_parent(parent: int) -> None:
    """End this process when process ``parent`` ends, however it ends (SIGKILL included).

    Linux: the kernel sends SIGKILL on the parent's death (``prctl(PR_SET_PDEATHSIG)``; the pool's
    processes are started by the scheduler's main thread, whose end is the process's end).
    Everywhere: a daemon thread checks every 0.5 s that the parent is still this process's parent.
    """
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):   # no prctl: the watchdog below still works
            pass
    if os.getppid() != parent:   # the parent died before the line above
        os._exit(1)

    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)
    threading.Thread(target=watch, name="dem-lab-parent-watchdog", daemon=True).start()


def _pool_task(task: dict) -> dict:
    return run_test(task, _QUEUE.put)


def _dask_task(task: dict, queue_name: str) -> dict:
    try:
        from distributed import Queue
        q = Queue(queue_name)
        emit = q.put
    except Exception:  # noqa: BLE001 - progress is optional
        emit = None
    return run_test(task, emit)


# ============================================================================ progress
class Progress:
    """tqdm bars: the programme (tests, fractional by stages, with time remaining) and one per
    running test (stages); without a terminal, one line per finished test."""

    def __init__(self, total: int, done: int, enabled: bool):
        self.enabled, self.total, self.done = enabled, total, done
        self.running: dict[str, list] = {}   # id -> [stages_done, n, bar]
        self.slots: dict[str, int] = {}
        self.overall = None
        if enabled:
            from tqdm.auto import tqdm
            self._tqdm = tqdm
            self.overall = tqdm(total=total, initial=done, desc="programme", unit="test", position=0,
                                bar_format="{l_bar}{bar}| {n:.1f}/{total} tests [{elapsed}<{remaining}]")

    def handle(self, msg) -> None:
        kind, tid = msg[0], msg[1]
        if kind == "start":
            _, _, first, n = msg
            bar = None
            if self.enabled:
                slot = min(set(range(1, len(self.slots) + 2)) - set(self.slots.values()))
                self.slots[tid] = slot
                bar = self._tqdm(total=n, initial=first, desc=tid, unit="stage", position=slot, leave=False)
            self.running[tid] = [first, n, bar]
        elif kind == "stage" and tid in self.running:
            _, _, k, n, label = msg
            entry = self.running[tid]
            entry[0] = k
            if entry[2] is not None:
                entry[2].n = k
                entry[2].set_postfix_str(label, refresh=True)
        self._refresh()

    def finish(self, result: dict) -> None:
        entry = self.running.pop(result["test_id"], None)
        self.slots.pop(result["test_id"], None)
        if entry and entry[2] is not None:
            entry[2].close()
        self.done += 1
        line = f"{result['status']:6s} {result['test_id']} ({result.get('seconds', 0):.1f} s)"
        if result["status"] == "failed":
            line += f": {result.get('error', '')}"
        if self.enabled:
            self.overall.write(line, file=sys.stderr)
        else:
            print(f"[{self.done}/{self.total}] {line}", file=sys.stderr, flush=True)
        self._refresh()

    def _refresh(self) -> None:
        if self.overall is not None:
            self.overall.n = self.done + sum(k / max(n, 1) for k, n, _ in self.running.values())
            self.overall.refresh()

    def close(self) -> None:
        for _, _, bar in self.running.values():
            if bar is not None:
                bar.close()
        if self.overall is not None:
            self.overall.close()


# ============================================================================ the scheduler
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


def _set_quietly(manifest: Manifest, tid: str, status: str, **info) -> None:
    """``manifest.set`` on the way out of a failing run: a manifest that cannot be written any more
    (the directory became read-only) keeps the status it has, which resume treats the same."""
    try:
        manifest.set(tid, status, **info)
    except OSError:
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


def _record(manifest: Manifest, bars: Progress, result: dict) -> None:
    info = {k: result[k] for k in ("stages_done", "seconds", "steps", "error", "traceback") if k in result}
    info["seconds"] = round(info.get("seconds", math.nan), 3)
    info["finished"] = now()
    manifest.set(result["test_id"], result["status"], **info)
    bars.finish(result)


def _unfinished(manifest: Manifest, tid: str, since: float, note: str) -> None:
    """A test that did not report its end (interrupted, or its worker died): ``pending``, unless its
    result file was written since ``since`` (``time.time()`` when it started; the write is atomic, so
    a file there is whole): then ``done``, which the worker only failed to report."""
    result = manifest.directory / manifest.tests[tid]["file"]
    try:
        written = result.stat().st_mtime >= since
    except OSError:
        written = False
    if written:
        with contextlib.suppress(OSError):   # the checkpoint rule: none for a done test
            (manifest.directory / CHECKPOINTS / f"{tid}.nc").unlink(missing_ok=True)
        _set_quietly(manifest, tid, "done", stages_done=manifest.tests[tid]["stages"], finished=now(),
                     note="result file written; the run ended before the worker reported it")
    else:
        _set_quietly(manifest, tid, "pending", note=note)


def _workers_lost(manifest: Manifest, tid: str, exc: BaseException, since: float):
    """A pool worker died: ``tid`` stays pending (resumable; done if its result was written) and the
    run stops with WorkersLost."""
    _unfinished(manifest, tid, since, f"worker process died ({exc}); continue with dem-lab resume")
    raise WorkersLost(f"a worker process died while running {tid} ({exc}); finished tests and "
                      f"checkpoints are kept: continue with dem-lab resume {manifest.directory}") from exc


def _schedule(manifest, prog, todo, executor, capacity, submit, drain, bars, check) -> None:
    """Keep ``capacity`` tests in flight on ``executor``; drain progress; record results; ``check()``
    (a stop request) at least every quarter second."""
    pending, inflight, since = deque(todo), {}, {}
    try:
        while pending or inflight:
            check()
            while pending and len(inflight) < capacity:
                t = pending.popleft()
                since[t.test_id] = time.time()
                manifest.set(t.test_id, "running", started=now())
                try:
                    inflight[submit(prog.task(t, manifest.directory))] = t.test_id
                except BrokenProcessPool as exc:   # a worker died before this test could start
                    _workers_lost(manifest, t.test_id, exc, since[t.test_id])
            done, _ = cf.wait(list(inflight), timeout=0.25, return_when=cf.FIRST_COMPLETED)
            drain()
            for fut in done:
                tid = inflight.pop(fut)
                try:
                    result = fut.result()
                except BrokenProcessPool as exc:   # not the test's fault: it stays resumable
                    _workers_lost(manifest, tid, exc, since[tid])
                except Exception as exc:  # noqa: BLE001 - the task could not run (e.g. KilledWorker)
                    result = {"test_id": tid, "status": "failed", "stages_done": 0,
                              "error": f"worker: {type(exc).__name__}: {exc}"}
                _record(manifest, bars, result)
    except BaseException:
        for tid in inflight.values():
            _unfinished(manifest, tid, since[tid], "interrupted; continue with dem-lab resume")
        raise


def _run_pool(manifest, prog, todo, workers, bars, check) -> None:
    warm_up(check, prog.specimen.get("boundary", "walls"))
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    executor = cf.ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker, initargs=(q, os.getpid()))

    def drain():
        while True:
            try:
                bars.handle(q.get_nowait())
            except queue_mod.Empty:
                return
    try:
        _schedule(manifest, prog, todo, executor, workers, lambda task: executor.submit(_pool_task, task),
                  drain, bars, check)
    except BaseException:
        _stop_pool(executor)
        raise
    else:
        executor.shutdown(wait=True)
    finally:
        q.close()


def _stop_pool(executor, grace: float = 5.0) -> None:
    """Stop the pool's processes now (SIGTERM, then SIGKILL after ``grace`` s) and shut the executor down."""
    procs = list((getattr(executor, "_processes", None) or {}).values())
    for p in procs:
        p.terminate()
    deadline = time.monotonic() + grace
    for p in procs:
        p.join(max(deadline - time.monotonic(), 0.0))
        if p.is_alive():
            p.kill()
            p.join(1.0)
    executor.shutdown(wait=False, cancel_futures=True)


def _run_dask(manifest, prog, todo, dask, workers, bars, check) -> None:
    """Tasks on a Dask distributed cluster: ``dask`` is a Client, a scheduler address, or
    ``"local"`` (a LocalCluster of ``workers`` single-threaded processes, default one per CPU);
    ``workers`` tests in flight (default: the cluster's threads). Workers must see the
    output directory at the same path (shared file system)."""
    from distributed import Client, LocalCluster, Queue

    own = []
    if isinstance(dask, Client):
        client = dask
    elif dask == "local":
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1)
        client = Client(cluster)
        own = [client, cluster]
    else:
        client = Client(dask)
        own = [client]
    warm_up(check, prog.specimen.get("boundary", "walls"))
    try:
        qname = f"dem-lab-progress-{uuid.uuid4().hex}"
        q = Queue(qname, client=client)
        capacity = workers or max(sum(client.nthreads().values()), 1)
        executor = client.get_executor(pure=False)

        def drain():
            try:
                for msg in q.get(batch=True):
                    bars.handle(tuple(msg))
            except Exception:  # noqa: BLE001 - progress is optional
                pass
        try:
            _schedule(manifest, prog, todo, executor, capacity, lambda task: executor.submit(_dask_task, task, qname),
                      drain, bars, check)
        except BaseException:
            executor.shutdown(wait=False)
            raise
    finally:
        for obj in own:
            obj.close()
