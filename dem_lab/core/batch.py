"""Batched kernel: many independent specimens (any sizes) advanced in one call.

:func:`run_steps_batch` is one compiled call that advances the specimens listed in ``order``,
each by the serial kernel :func:`~dem_lab.core.parallel.run_steps_serial` (bit-identical to the
reference :func:`~dem_lab.core.integrator.run_steps`). Its arguments are,
per state field, a ``numba.typed.List`` holding each specimen's own array (no copies: the kernel
writes the simulations' arrays in place). Specimens share nothing, so there are no races and
every specimen's result is bit-identical to ``Simulation.run`` on its own.

:func:`step_batch` is the Python face. On ``T`` threads (at most ``numba.get_num_threads()``, set
with :func:`~dem_lab.core.parallel.threads`, and one per ``MIN_WORK_PER_THREAD`` particle-steps of
the request, :func:`thread_count`) the specimens are split into ``T`` groups of near-equal
work (``n x steps``, :func:`groups_by_work`); the calling thread and ``T - 1`` pooled OS threads
each step one group in one :func:`run_steps_batch` call, concurrently: the kernel releases the
GIL (``nogil``). One call per thread, not per specimen: a call's dispatch (about 20 us for the
typed-list arguments) is as long as 10 steps of a 150-disc specimen, and the vector env asks
for 20 steps at a time. OS threads block instead of spinning while they wait, so on a machine
whose cores are busy with other work the batch stays near the speed of the one-by-one loop,
where a ``prange`` over specimens (OpenMP threads spinning at every barrier) ran at 0.3-0.6x of
it (docs/benchmarks.md). It books each specimen's ``info`` with ``Simulation.account`` exactly as
``Simulation.run`` does (the contact table of an overflowing specimen grows and its remaining
steps run in another round) and returns the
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

from .jit import kernel
from .parallel import _run_steps_parallel
from .simulation import Simulation, SimulationError
from .walls import WALL_AXIS, WALL_SIDE

SIM_FIELDS = ("pos", "vel", "omega", "radius", "inv_mass", "inv_inertia", "wall_pos", "wall_vel", "pos_ref",
              "force", "torque", "wall_load", "wall_shear", "wall_contacts", "wall_load_mean")
CONTACT_FIELDS = ("pair_i", "pair_j", "pair_fs", "pair_fn", "pair_ft", "n_pairs", "wall_fs", "wall_fn", "wall_ft")


@kernel(nogil=True)
def run_steps_batch(pos, vel, omega, radius, inv_mass, inv_inertia, wall_pos, wall_vel, pos_ref,
                    force, torque, wall_load, wall_shear, wall_contacts, wall_load_mean,
                    pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs, wall_fs, wall_fn, wall_ft,
                    wall_axis, wall_side, params, mu_w, n_steps, force_rebuild, order, info):
    """Advance specimen ``b`` by ``n_steps[b]`` steps of ``parallel.run_steps_serial`` for each ``b`` in
    ``order``.

    List arguments hold one array per specimen (the arguments of ``run_steps`` of the same
    name); ``params[b] = [kn, ks, etan, etas, mu, kn_w, ks_w, etan_w, etas_w, p_s, dt, alpha,
    skin]``, ``mu_w[b]`` the four wall friction coefficients; ``info[b]`` is ``run_steps``' ``info``
    of specimen ``b``. Calls with disjoint ``order`` may run concurrently.
    """
    for q in range(order.shape[0]):
        b = order[q]
        c = params[b]
        _run_steps_parallel(pos[b], vel[b], omega[b], radius[b], inv_mass[b], inv_inertia[b], wall_pos[b],
                            wall_vel[b], wall_axis, wall_side, pair_i[b], pair_j[b], pair_fs[b], pair_fn[b],
                            pair_ft[b], n_pairs[b],
                            wall_fs[b], wall_fn[b], wall_ft[b], pos_ref[b],
                            c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], mu_w[b], c[9],
                            c[10], c[11], c[12], n_steps[b], force_rebuild[b],
                            force[b], torque[b], wall_load[b], wall_shear[b], wall_contacts[b], wall_load_mean[b],
                            info[b], 1)


# A request smaller than this many particle-steps per thread runs faster on one thread: waking a
# pooled thread and waiting for it costs 0.1-0.3 ms on the 2-core VM of docs/benchmarks.md, where
# 8 x 150 discs x 20 steps (24 000 particle-steps) ran at 0.75x of one after another on 2 threads,
# 2 x 800 x 20 (32 000) at 0.99x, 8 x 300 x 20 (48 000) at 1.08x and 4 x 800 x 20 at 1.15x.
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


_sim_arrays = operator.attrgetter(*SIM_FIELDS)
_contact_arrays = operator.attrgetter(*CONTACT_FIELDS)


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
        return tuple(itertools.chain.from_iterable(_sim_arrays(s) + _contact_arrays(s.contacts) for s in sims))

    def get(self, sims):
        if not self.holds(sims):
            arrays = self._arrays(sims)
            k = len(SIM_FIELDS) + len(CONTACT_FIELDS)
            self.lists = tuple(typed.List(arrays[f::k]) for f in range(k))
            self.arrays = arrays
        return self.lists


_cache = _Lists()


def batchable(sims) -> bool:
    """True when ``sims`` can go through :func:`step_batch` with the results of their own ``run``:
    distinct ``Simulation`` objects on the serial kernel (``threads`` None or 1) whose arrays have
    the kernel's layout."""
    if len({id(s) for s in sims}) != len(sims) or not all(isinstance(s, Simulation) for s in sims):
        return False
    if any(s.threads not in (None, 1) for s in sims):
        return False
    if _cache.holds(sims):  # these very arrays were checked when the lists were built
        return True
    for s in sims:
        for f in SIM_FIELDS:
            if not getattr(s, f).flags.c_contiguous:
                return False
        for f in CONTACT_FIELDS:
            if not getattr(s.contacts, f).flags.c_contiguous:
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
        params = np.empty((len(group), 13))
        mu_w = np.empty((len(group), 4))
        for b, s in enumerate(group):
            *c, mu = s.material.contact_params()
            params[b, :9] = c
            params[b, 9:] = s.p_s, s.dt, s.local_damping, s.skin
            mu_w[b] = mu
        rebuild = np.array([bool(s._needs_build) for s in group])
        info = np.zeros((len(group), 4), dtype=np.int64)
        args = (*_cache.get(group), WALL_AXIS, WALL_SIDE, params, mu_w, n_steps, rebuild)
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
