"""The one stage driver: runs stages on one cell, or on many in lockstep (the vector env and sweeps).

Each cell's stage is a generator of step requests (``TriaxialCell.stage_steps``): a number of DEM steps,
or a compiled servo loop that runs until its stage needs Python (``core.servo_loop``). The driver
(:func:`drive_batch`) advances all of them together: it gathers every pending request, runs the DEM
steps of all cells (``advance_all``), and resumes each generator. A cell whose stage fails gets its
exception in the result list; the others carry on. :func:`drive` is the same driver on one cell,
raising what its stage raises: ``TriaxialCell``'s stage methods and the programme runner use it.
"""

from __future__ import annotations

from ..core import SimulationError
from ..core.batch import batchable, step_batch, thread_count
from ..core.servo_loop import run_loops


def advance_all(sims, steps) -> list:
    """Advance each simulation ``sims[k]`` by ``steps[k]`` steps; return the exception or None each.

    A request may also be a compiled servo loop (``core.servo_loop.ServoLoop``: a stress-controlled
    stage runs many servo intervals in one call). The loops run together on OS threads
    (``core.servo_loop.run_loops``) when their simulations step on one thread and the work (discs x
    steps to the next record) is worth more than one (``thread_count``); any other request after them.

    When several simulations request the same number of steps and the request is worth more
    than one of Numba's threads (``core.batch.thread_count``: enough particle-steps per thread to
    pay for waking one; ``dem_lab.core.threads(n)`` sets the thread count), they go through the
    batched kernel (``core.batch.step_batch``: the specimens split over the threads, results and
    errors bit-identical to the loop below); otherwise one after another, which is faster on one
    thread than the batched kernel.
    """
    loops = [k for k, n in enumerate(steps) if hasattr(n, "run")]
    if loops:
        errors = [None] * len(sims)
        n_threads = 1
        if all(sims[k].threads in (None, 1) for k in loops):
            n_threads = thread_count(sum(sims[k].n * max(steps[k].due - sims[k].step_count, 1) for k in loops),
                                     len(loops))
        for k, err in zip(loops, run_loops([steps[k] for k in loops], n_threads), strict=True):
            errors[k] = err
        for k in range(len(sims)):
            if k not in loops:
                errors[k] = _advance(sims[k], steps[k])
        return errors
    steps = [int(n) for n in steps]
    if (len(sims) > 1 and len(set(steps)) == 1 and steps[0] > 0
            and thread_count(steps[0] * sum(s.n for s in sims), len(sims)) > 1 and batchable(sims)):
        return step_batch(sims, steps)
    return [_advance(sim, n) for sim, n in zip(sims, steps, strict=True)]


def _advance(sim, n: int):
    """Run ``n`` steps on ``sim``; the exception or None."""
    try:
        sim.run(int(n))
    except SimulationError as exc:
        return exc
    return None


def drive(cell, steps, check=None):
    """Drive the stage generator ``steps`` on ``cell`` to its end; return the stage's value, or raise
    what the stage raised. ``check()`` as in :func:`drive_batch`."""
    result = drive_batch([cell], [steps], check)[0]
    if isinstance(result, Exception):
        raise result
    return result


def drive_batch(cells, stage_generators, check=None) -> list:
    """Drive ``stage_generators[k]`` on ``cells[k]`` together until every stage has ended.

    Returns, per cell, the stage's return value or the exception (``StageError``,
    ``ValueError``) that ended it. ``check()``, if given, is called before each DEM step call and
    may raise to stop (a stop request of the runner: the exception propagates, between two calls).
    """
    results = [None] * len(cells)
    pending = {}
    for k, gen in enumerate(stage_generators):
        try:
            pending[k] = next(gen)
        except StopIteration as stop:
            results[k] = stop.value
        except Exception as exc:  # noqa: BLE001 - handed back to the caller per cell
            results[k] = exc
    while pending:
        if check is not None:
            check()
        keys = list(pending)
        errors = advance_all([cells[k].sim for k in keys], [pending[k] for k in keys])
        for k, err in zip(keys, errors, strict=True):
            gen = stage_generators[k]
            try:
                pending[k] = gen.throw(err) if err is not None else gen.send(None)
            except StopIteration as stop:
                results[k] = stop.value
                del pending[k]
            except Exception as exc:  # noqa: BLE001
                results[k] = exc
                del pending[k]
    return results
