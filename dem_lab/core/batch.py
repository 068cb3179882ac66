"""Batched kernel: many independent specimens (any sizes) advanced in one call.

:func:`run_steps_batch` is one compiled call that advances the specimens listed in ``order``,
each by the step loop :func:`~dem_lab.core.stepping.step_loop` on one disc range (the serial
kernel of ``Simulation.run``). Its arguments are ``numba.typed.List`` of each specimen's
``discs``, ``walls`` (the boundary: walls or periodic cells, one kind per call) and ``contacts``
tuples (``state.DISC_FIELDS`` ...: the simulations' own arrays, no copies; the kernel writes them
in place) and each specimen's contact laws and step parameters, as arrays of one entry per specimen.
Specimens share nothing, so there are no races and every specimen's result is bit-identical to
``Simulation.run`` on its own.

:func:`step_batch` is the Python face. On ``T`` threads (at most ``numba.get_num_threads()``, set
with :func:`~dem_lab.core.parallel.threads`, and one per ``MIN_WORK_PER_THREAD`` particle-steps of
the request, :func:`thread_count`) the specimens are split into ``T`` groups of near-equal
work (``n x steps``, :func:`groups_by_work`); the calling thread and ``T - 1`` pooled OS threads
each step one group in one :func:`run_steps_batch` call, concurrently: the kernel releases the
GIL (``nogil``). One call per thread, not per specimen: a call's dispatch (typed-list arguments)
is as long as several steps of a small specimen, and the vector env asks for 20 steps at a
time. OS threads block instead of spinning while they wait, so on a machine whose cores are
busy with other work the batch stays near the speed of the one-by-one loop, where a ``prange``
over specimens (OpenMP threads spinning at every barrier) ran well below it
(docs/benchmarks.md). The pool does not use Numba's threading layer. It books each specimen's
``info`` with ``Simulation.account`` exactly as ``Simulation.run`` does (the contact table of an
overflowing specimen grows and its remaining steps run in another round) and returns the
:class:`~dem_lab.core.simulation.SimulationError` of each failed specimen.
"""

from __future__ import annotations

import functools
import itertools
import operator
import os
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np
from numba import typed

from .contact_law import PairLaw, pair_law_of
from .jit import kernel
from .simulation import Simulation, SimulationError
from .state import contacts_of, discs_of
from .stepping import step_loop
from .walls import WallLaw, wall_law_of


@kernel(nogil=True)
def run_steps_batch(discs, walls, contacts, pair_laws, wall_laws, steps, n_steps, force_rebuild, order, info):
    """Advance specimen ``b`` by ``n_steps[b]`` steps of ``stepping.step_loop`` (one disc range) for each
    ``b`` in ``order``; ``info[b]`` is its ``info``.

    ``discs[b]``, ``walls[b]``, ``contacts[b]`` are specimen ``b``'s tuples; ``pair_laws`` and
    ``wall_laws`` the fields of ``contact_law.PairLaw`` and ``walls.WallLaw`` as arrays, one entry per
    specimen (:func:`columns`), and ``steps = (dt, alpha, skin)`` arrays of the same kind. Calls with
    disjoint ``order`` may run concurrently.
    """
    pair, wall = PairLaw(*pair_laws), WallLaw(*wall_laws)
    dt, alpha, skin = steps
    for q in range(order.shape[0]):
        b = order[q]
        step_loop(discs[b], walls[b], contacts[b], (pair_law_of(pair, b), wall_law_of(wall, b), dt[b], alpha[b],
                                                    skin[b]), n_steps[b], force_rebuild[b], info[b], 1)


def columns(records) -> tuple:
    """Records of one kind (one per specimen) as a tuple of arrays, one per field: entry ``b`` of each is
    record ``b``'s field (an array field becomes a row)."""
    return tuple(map(np.array, zip(*records, strict=True)))


# A request smaller than this many particle-steps per thread runs faster on one thread: waking a
# pooled thread and waiting for it costs more than the steps it takes over (docs/benchmarks.md,
# "Batched kernel": the vector env's 8 x 150 discs x 20 steps ran slower on 2 threads than one
# after another, 4 x 800 x 20 faster).
MIN_WORK_PER_THREAD = 25_000


def thread_count(work: int, n_sims: int) -> int:
    """Threads worth using for a request of ``work`` particle-steps over ``n_sims`` simulations: one
    per ``MIN_WORK_PER_THREAD``, at least 1, at most ``n_sims`` and Numba's thread count."""
    return max(1, min(numba.get_num_threads(), n_sims, work // MIN_WORK_PER_THREAD))


@functools.lru_cache(maxsize=64)
def groups_by_work(work: tuple, n_groups: int) -> tuple:
    """Split specimen indices into ``n_groups`` ``order`` arrays of near-equal total ``work``:
    largest first, each to the group with the least work so far (LPT scheduling, Graham 1969).
    Cached: a batch asks for the same split every request."""
    loads = [0] * n_groups
    members = [[] for _ in range(n_groups)]
    for b in sorted(range(len(work)), key=lambda b: -work[b]):
        g = loads.index(min(loads))
        members[g].append(b)
        loads[g] += work[b]
    return tuple(np.array(m, dtype=np.int64) for m in members if m)


class _Pool:
    """OS threads for the batch groups, made again after a fork (threads do not survive it)."""

    def __init__(self):
        self.pid = None
        self.executor = None
        self.size = 0

    def get(self, size: int) -> ThreadPoolExecutor:
        if self.pid != os.getpid() or self.size < size:
            self.executor = ThreadPoolExecutor(max_workers=size, thread_name_prefix="dem-lab-batch")
            self.pid, self.size = os.getpid(), size
        return self.executor


_pool = _Pool()




class _Lists:
    """Typed lists of the simulations' arrays, rebuilt only when some array object changed
    (the check is by identity, in C: it runs before every batched call)."""

    def __init__(self):
        self.arrays = ()
        self.lists = ()

    def holds(self, sims) -> bool:
        """True when the lists were built from exactly these simulations' arrays."""
        arrays = self._arrays(sims)
        return len(arrays) == len(self.arrays) and all(map(operator.is_, arrays, self.arrays))

    @staticmethod
    def _arrays(sims) -> tuple:
        return tuple(itertools.chain.from_iterable(discs_of(s) + s.boundary_of(s) + contacts_of(s.contacts)
                                                   for s in sims))

    def get(self, sims):
        """``(discs, walls, contacts)``: typed lists of the simulations' tuples."""
        if not self.holds(sims):
            self.lists = (typed.List([discs_of(s) for s in sims]), typed.List([s.boundary_of(s) for s in sims]),
                          typed.List([contacts_of(s.contacts) for s in sims]))
            self.arrays = self._arrays(sims)
        return self.lists


_cache = _Lists()


def batchable(sims) -> bool:
    """True when ``sims`` can go through :func:`step_batch` with the results of their own ``run``:
    distinct ``Simulation`` objects of one boundary (walls, or periodic cells) on the serial kernel
    (``threads`` None or 1) whose arrays have the kernel's layout."""
    if len({id(s) for s in sims}) != len(sims) or not all(isinstance(s, Simulation) for s in sims):
        return False
    if len({s.boundary for s in sims}) > 1:
        return False
    if any(s.threads not in (None, 1) for s in sims):
        return False
    if _cache.holds(sims):  # these very arrays were checked when the lists were built
        return True
    for s in sims:
        if not all(a.flags.c_contiguous for a in discs_of(s) + s.boundary_of(s) + contacts_of(s.contacts)):
            return False
    return True


def step_batch(sims, steps) -> list:
    """Advance each ``sims[k]`` by ``steps[k]`` steps in batched kernel calls on the current Numba
    threads; return, per simulation, ``None`` or the :class:`SimulationError` that stopped it.

    Equivalent, bit for bit, to calling ``sims[k].run(steps[k])`` one after another.
    """
    sims = list(sims)
    remaining = np.array([int(n) for n in steps], dtype=np.int64)
    if remaining.size != len(sims):
        raise ValueError(f"{len(sims)} simulations but {remaining.size} step counts")
    errors = [None] * len(sims)
    while True:
        live = [k for k in range(len(sims)) if remaining[k] > 0 and errors[k] is None]
        if not live:
            return errors
        group = [sims[k] for k in live]
        n_steps = remaining[live]
        laws = (columns([s.pair_law() for s in group]), columns([s.material.wall_law() for s in group]),
                columns([(s.dt, s.local_damping, s.skin) for s in group]))
        rebuild = np.array([bool(s.needs_build) for s in group])
        info = np.zeros((len(group), 4), dtype=np.int64)
        args = (*_cache.get(group), *laws, n_steps, rebuild)
        work = tuple(int(n) * s.n for n, s in zip(n_steps, group, strict=True))
        orders = groups_by_work(work, thread_count(sum(work), len(group)))
        pending = [_pool.get(len(orders) - 1).submit(run_steps_batch, *args, order, info) for order in orders[1:]]
        run_steps_batch(*args, orders[0], info)
        for f in pending:
            f.result()
        for b, k in enumerate(live):
            try:
                remaining[k] -= sims[k].account(*(int(v) for v in info[b]))
            except SimulationError as exc:
                errors[k] = exc
