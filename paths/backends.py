"""Scheduling backends of a programme run: a local process pool or a Dask cluster, and the bookkeeping
of tests in flight (``paths.runner``'s module docstring).

Worker processes load the Numba kernels from the on-disk cache, which the scheduling process warms
once before the pool starts (``execution.warm_up``); they ignore SIGINT (the scheduler stops them)
and die with the scheduling process (``hygiene.die_with_parent``).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import math
import multiprocessing as mp
import os
import queue as queue_mod
import signal
import time
import uuid
from collections import deque
from concurrent.futures.process import BrokenProcessPool

from .execution import CHECKPOINTS, run_test, warm_up
from .hygiene import _thread_progress_lock, die_with_parent
from .manifest import Manifest, now
from .progress import Progress


class WorkersLost(RuntimeError):
    """The process pool broke (a worker was killed); the run is resumable."""



_QUEUE = None


def _init_worker(q, parent: int) -> None:
    global _QUEUE
    _QUEUE = q
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the scheduler stops the pool on Ctrl-C
    die_with_parent(parent)
    _thread_progress_lock()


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


def _set_quietly(manifest: Manifest, tid: str, status: str, **info) -> None:
    """``manifest.set`` on the way out of a failing run: a manifest that cannot be written any more
    (the directory became read-only) keeps the status it has, which resume treats the same."""
    try:
        manifest.set(tid, status, **info)
    except OSError:
        pass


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


def _schedule(manifest, prog, todo, executor, capacity, submit, drain, bars, check, halt=None) -> None:
    """Keep ``capacity`` tests in flight on ``executor``; drain progress; record results; ``check()``
    (a stop request) at least every quarter second. On a stop, ``halt()`` (if given) ends the workers
    before the tests in flight are settled: a worker still running could otherwise write its result
    file after its test was set back to ``pending``."""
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
        if halt is not None:
            halt()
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
                  drain, bars, check, halt=lambda: _stop_pool(executor))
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

