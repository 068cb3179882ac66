"""Multi-threaded steps (``prange``): disc ranges, one parallel pass per step, no shared writes.

The step kernel ``stepping.run_steps`` cut into ``T`` ranges (``n_ranges``) runs each step as one
parallel pass (:func:`step_ranges`) with the same physics as on one range (seed section 3.1,
Eq. 5, 7-8). The discs are cut into ``T`` ranges of consecutive indices (:func:`partition`, at
every Verlet rebuild; with the spatial numbering of the specimens a range is a band of the
specimen) and thread ``t`` owns range ``t``: it alone writes the force, torque, wall contacts and
new state of its discs, and the history of the pairs whose first disc ``i`` it owns. Thread ``t``

1. zeroes the force and torque of its discs;
2. evaluates its *incoming* pairs (first disc in an earlier range, second disc its own) and adds
   their reaction to its discs only: a pair across two ranges is evaluated by both owners
   (through the one ``contact_law.pair_contact``, so with the same bits), which costs the few
   pairs along the range borders instead of a second pass over the discs;
3. evaluates its own pairs (the ``(i, j)``-sorted list's pairs with ``i`` in its range), storing
   their history, normal and tangential force, and adds each to ``i`` and, when it owns it, ``j``;
4. adds the wall contacts of its discs and advances them (``boundary.advance``: in a periodic
   cell, the homogeneous deformation and the update).

A thread reads the discs and pair histories of other ranges only for the pairs across a
border, and then from a snapshot of them (``old``: the discs of those pairs and their
histories, copied before each pass by :func:`snapshot`): what a thread reads is never written in
the same pass. The wall sums are added serially in disc order after the pass.

Results: every disc's forces are summed in the one-range order (its incoming pairs come before
its own pairs in the sorted list), so results on any number of ranges and threads are
bit-identical to one range, and to each other run to run.

Threads and threading layers
----------------------------
Thread counts are set with :func:`threads`, a context manager over ``numba.set_num_threads``.
The pass synchronises its threads once per step, so it needs free cores: with other busy
processes on the machine (and Linux's per-session CPU shares, ``sched_autogroup``) the extra
threads get no extra CPU and every step waits for a descheduled thread; it then runs far
slower than on one thread (docs/benchmarks.md). So ``Simulation(threads=n)`` does not trust
the thread count blindly: a :class:`KernelChooser` times the serial and the parallel kernel side
by side on a scratch copy of the state (a probe), runs the faster one, and probes again after
``REPROBE_FACTOR`` times the probe's wall time of running, so that probing costs at most about
``1 / REPROBE_FACTOR`` of the run. The two kernels give the same bits, so the choice changes the
speed only, never the results.

It also needs a threading layer that starts a pass quickly. Numba picks TBB whenever ``libtbb``
is installed, and on TBB (and on Numba's own ``workqueue``) this kernel runs no faster on two
threads than on one, where OpenMP scales (docs/benchmarks.md, "Threading layer"). So importing
``dem_lab.core`` puts ``omp`` first in Numba's layer priority unless the user chose a layer
(``NUMBA_THREADING_LAYER`` or ``NUMBA_THREADING_LAYER_PRIORITY``), and :func:`parallel_layer`
tells whether the layer Numba loaded is one the kernel scales on (``SCALING_LAYERS``); when it
is not, ``Simulation(threads=n)`` steps on the calling thread and says so once (a
``RuntimeWarning``). The batched kernel (``core.batch``) runs on its own OS threads and does not
depend on the layer.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
import warnings

import numba
import numpy as np
from numba import prange

from .boundary import advance, pair_frame
from .contact_law import add_pair, pair_contact, pair_forces
from .jit import kernel

#: layers on which the parallel step kernel measured faster on two threads than on one
SCALING_LAYERS = ("omp",)
#: the order in which Numba tries layers unless the user set one
LAYER_PRIORITY = ["omp", "tbb", "workqueue"]


def _prefer_omp() -> None:
    if "NUMBA_THREADING_LAYER" in os.environ or "NUMBA_THREADING_LAYER_PRIORITY" in os.environ:
        return
    if str(numba.config.THREADING_LAYER).lower() == "default":
        numba.config.THREADING_LAYER_PRIORITY = list(LAYER_PRIORITY)


_prefer_omp()


@kernel(parallel=True)
def _start_layer(n):
    total = 0
    for k in prange(n):
        total += k
    return total


def threading_layer() -> str:
    """The threading layer Numba has loaded in this process (``omp``, ``tbb`` or ``workqueue``),
    loading it by a tiny parallel loop when nothing has run in parallel yet."""
    try:
        return numba.threading_layer()
    except ValueError:  # no parallel function has run: start the layer
        _start_layer(2)
        return numba.threading_layer()


_warned = []


def parallel_layer() -> bool:
    """True when the loaded threading layer is one the parallel step kernel scales on
    (``SCALING_LAYERS``); otherwise warn once per process and return False."""
    layer = threading_layer()
    if layer in SCALING_LAYERS:
        return True
    if not _warned:
        _warned.append(layer)
        warnings.warn(f"Numba threading layer {layer!r}: dem-lab's parallel step kernel runs no faster on it than "
                      "on one thread, so Simulation(threads=n) steps on the calling thread (results are the same); "
                      "for threads, let Numba use OpenMP (NUMBA_THREADING_LAYER=omp, needs libgomp) - "
                      "docs/benchmarks.md, 'Threading layer'", RuntimeWarning, stacklevel=4)
    return False


@contextlib.contextmanager
def threads(n: int | None):
    """Run the enclosed block with ``n`` Numba threads and restore the previous count on exit.

    ``n = None`` leaves the count as it is. ``n`` must lie in ``1 .. numba.config.NUMBA_NUM_THREADS``
    (the pool size, by default the number of CPUs).
    """
    if n is None:
        yield
        return
    n = check_threads(n)
    prev = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield
    finally:
        numba.set_num_threads(prev)


def check_threads(n) -> int:
    """Validate a thread count; return it as ``int``."""
    limit = numba.config.NUMBA_NUM_THREADS
    if isinstance(n, bool) or int(n) != n or not 1 <= int(n) <= limit:
        raise ValueError(f"threads = {n!r}: need an integer in 1 .. {limit} (NUMBA_NUM_THREADS)")
    return int(n)


# cost of integrating a disc in units of one pair evaluation, for balancing the ranges
DISC_COST = 1.0


@kernel
def partition(pair_i, pair_j, n_pairs, n_discs, disc_lo, pair_lo, pair_cut, inc_start, inc_idx, halo):
    """Cut discs ``0 .. n_discs`` into ``T = len(disc_lo) - 1`` ranges ``disc_lo[t] .. disc_lo[t + 1]``
    of near-equal work (pairs with their first disc in the range plus ``DISC_COST`` per disc);
    ``pair_lo[t] .. pair_lo[t + 1]`` are the pairs of the ``(i, j)``-sorted list whose ``i`` lies in
    range ``t``, ``pair_cut[t]`` the first of them whose ``j`` lies beyond the range (``pair_lo[t + 1]``
    when none), and ``inc_idx[inc_start[t] .. inc_start[t + 1]]`` the pairs with ``j`` in range ``t``
    and ``i`` in an earlier one, in list order (so ``inc_idx[:inc_start[-1]]`` lists every pair
    across ranges). Returns the number of discs of those pairs, listed in ``halo``."""
    n_blocks = disc_lo.shape[0] - 1
    if n_blocks == 1:  # the serial kernel: one range, nothing across
        disc_lo[0], disc_lo[1] = 0, n_discs
        pair_lo[0], pair_lo[1] = 0, n_pairs
        pair_cut[0] = n_pairs
        inc_start[:] = 0
        return 0
    firsts = pair_i[:n_pairs]
    total = n_pairs + DISC_COST * n_discs
    disc_lo[0] = 0
    for t in range(1, n_blocks):  # the first p whose work before it reaches t / T of the total
        lo, hi = disc_lo[t - 1], n_discs
        while lo < hi:
            mid = (lo + hi) // 2
            if np.searchsorted(firsts, mid) + DISC_COST * mid < total * t / n_blocks:
                lo = mid + 1
            else:
                hi = mid
        disc_lo[t] = lo
    disc_lo[n_blocks] = n_discs
    pair_lo[:] = np.searchsorted(firsts, disc_lo)
    m = 0  # the pairs across ranges, in list order (few: one pass, then sorted by range)
    for t in range(n_blocks):
        end = disc_lo[t + 1]
        pair_cut[t] = pair_lo[t + 1]
        for k in range(pair_lo[t], pair_lo[t + 1]):
            if pair_j[k] >= end:
                pair_cut[t] = min(pair_cut[t], k)
                inc_idx[m] = k
                m += 1
    cross = inc_idx[:m].copy()
    dest = np.searchsorted(disc_lo, pair_j[cross], side="right") - 1
    inc_start[:] = 0
    for q in range(m):
        inc_start[dest[q] + 1] += 1
    for t in range(n_blocks):
        inc_start[t + 1] += inc_start[t]
    fill = inc_start[:-1].copy()
    for q in range(m):  # stable: list order within each range
        inc_idx[fill[dest[q]]] = cross[q]
        fill[dest[q]] += 1
    discs = np.unique(np.concatenate((pair_i[cross], pair_j[cross])))
    n_halo = discs.shape[0]
    halo[:n_halo] = discs
    return n_halo


@kernel
def new_plan(n_discs, capacity, n_ranges):
    """Empty arrays of a cut into ``n_ranges`` ranges (:func:`partition`):
    ``(disc_lo, pair_lo, pair_cut, inc_start, inc_idx, halo)``."""
    many = n_ranges > 1
    return (np.zeros(n_ranges + 1, dtype=np.int64), np.zeros(n_ranges + 1, dtype=np.int64),
            np.zeros(n_ranges, dtype=np.int64), np.zeros(n_ranges + 1, dtype=np.int64),
            np.empty(capacity if many else 0, dtype=np.int64), np.empty(n_discs if many else 0, dtype=np.int64))


@kernel
def cut(plan, pair_i, pair_j, n_pairs, n_discs):
    """:func:`partition` into ``plan`` (from :func:`new_plan`); returns the number of halo discs."""
    disc_lo, pair_lo, pair_cut, inc_start, inc_idx, halo = plan
    return partition(pair_i, pair_j, n_pairs, n_discs, disc_lo, pair_lo, pair_cut, inc_start, inc_idx, halo)


@kernel
def range_pair_forces(discs, contacts, old, plan, t, law, dt, frame):
    """Pair forces (seed Eq. 5, 7-8) on the discs of range ``t`` (module docstring): the reactions
    of its incoming pairs on their second disc, then its own pairs on both discs (the second only
    when it lies in the range), updating their history and storing their ``N``, ``T``. Pairs
    across ranges are evaluated from the snapshot ``old = (pos, vel, omega, pair_fs)``; the
    range's first pairs up to ``pair_cut[t]`` all lie inside it and go through the one-range
    ``contact_law.pair_forces``. ``frame``: the pair frame of the boundary (``boundary.pair_frame``)."""
    pos, vel, omega, radius = discs[0], discs[1], discs[2], discs[3]
    force, torque = discs[7], discs[8]
    pair_i, pair_j, pair_fs, pair_fn, pair_ft = contacts[0], contacts[1], contacts[2], contacts[3], contacts[4]
    old_pos, old_vel, old_omega, old_fs = old
    disc_lo, pair_lo, pair_cut, inc_start, inc_idx = plan[0], plan[1], plan[2], plan[3], plan[4]
    lo, cut_at, hi, top = pair_lo[t], pair_cut[t], pair_lo[t + 1], disc_lo[t + 1]
    # unsigned indices throughout (see contact_law.pair_forces): a loop that does not start at a
    # literal 0 leaves its signed index unproven non-negative
    for q in range(inc_start[t], inc_start[t + 1]):
        k = np.uint64(inc_idx[np.uint64(q)])
        i = np.uint64(pair_i[k])
        j = np.uint64(pair_j[k])
        touching, fx, fy, t_force, _, _ = pair_contact(old_pos, old_vel, old_omega, radius, i, j, old_fs[k], law, dt,
                                                       frame)
        if touching:
            force[j, 0] -= fx
            force[j, 1] -= fy
            torque[j] += radius[j] * t_force
    pair_forces(pos, vel, omega, radius, pair_i[lo:cut_at], pair_j[lo:cut_at], pair_fs[lo:cut_at],
                pair_fn[lo:cut_at], pair_ft[lo:cut_at], cut_at - lo, law, dt, force, torque, frame)
    utop = np.uint64(top)
    # the range's last pairs, some reaching beyond it: pair_forces' loop body plus the choice of
    # arrays, kept apart from pair_forces so that the one-range loop carries no such branch
    for kk in range(cut_at, hi):
        k = np.uint64(kk)
        i = np.uint64(pair_i[k])
        j = np.uint64(pair_j[k])
        inside = j < utop
        # one inlined call on the chosen arrays (two calls, one per branch, were several times slower)
        at_pos = pos if inside else old_pos
        at_vel = vel if inside else old_vel
        at_omega = omega if inside else old_omega
        spring_old = pair_fs[k] if inside else old_fs[k]
        touching, fx, fy, t_force, spring, n_force = pair_contact(at_pos, at_vel, at_omega, radius, i, j, spring_old,
                                                                 law, dt, frame)
        pair_fs[k] = spring
        pair_fn[k] = n_force
        pair_ft[k] = t_force
        if touching:
            add_pair(force, torque, radius, i, j, fx, fy, t_force, inside)


@kernel
def new_snapshot(discs, contacts, n_ranges):
    """The arrays of a snapshot ``(pos, vel, omega, pair_fs)``: copies for several ranges (only their
    halo entries are used), the live arrays themselves for one range (nothing is read across)."""
    pos, vel, omega, pair_fs = discs[0], discs[1], discs[2], contacts[2]
    if n_ranges > 1:
        return np.empty_like(pos), np.empty_like(vel), np.empty_like(omega), np.empty_like(pair_fs)
    return pos, vel, omega, pair_fs


@kernel
def snapshot(discs, contacts, old, plan, n_halo):
    """Copy the state of the halo discs and the history of the pairs across ranges into ``old``,
    which the threads read while they update the live arrays."""
    pos, vel, omega, pair_fs = discs[0], discs[1], discs[2], contacts[2]
    old_pos, old_vel, old_omega, old_fs = old
    inc_start, cross, halo = plan[3], plan[4], plan[5]
    for q in range(n_halo):
        p = halo[q]
        old_pos[p, 0] = pos[p, 0]
        old_pos[p, 1] = pos[p, 1]
        old_vel[p, 0] = vel[p, 0]
        old_vel[p, 1] = vel[p, 1]
        old_omega[p] = omega[p]
    for q in range(inc_start[inc_start.shape[0] - 1]):
        old_fs[cross[q]] = pair_fs[cross[q]]


@kernel
def step_range(t, discs, walls, contacts, old, plan, side, pair_law, wall_law, dt, alpha, blk):
    """One step of disc range ``t``: zero its forces, add its pair forces (:func:`range_pair_forces`),
    then its wall contacts, and advance it (``boundary.advance``, results into ``blk[.][t]``);
    ``walls`` is the boundary and ``side`` its working arrays (``boundary.start_call``)."""
    force, torque = discs[7], discs[8]
    a = plan[0][t]
    b = plan[0][t + 1]
    force[a:b, :] = 0.0
    torque[a:b] = 0.0
    range_pair_forces(discs, contacts, old, plan, t, pair_law, dt, pair_frame(walls, side))
    blk[0][t], blk[1][t], blk[2][t], blk[3][t] = advance(walls, side, discs, contacts, wall_law, dt, alpha, a, b)


@kernel(parallel=True)
def step_ranges(discs, walls, contacts, old, plan, side, pair_law, wall_law, dt, alpha, blk):
    """:func:`step_range` of every disc range in parallel, range ``t`` on its own thread."""
    # the laws come as arguments of their own: a parallel loop takes a named tuple that is an
    # argument, not one unpacked from a tuple
    for t in prange(plan[0].shape[0] - 1):
        step_range(t, discs, walls, contacts, old, plan, side, pair_law, wall_law, dt, alpha, blk)


#: particle-steps of one timed probe run (tens of milliseconds of one core: longer than the
#: scheduler's time slice, so that a thread sharing its core with another process is seen waiting),
#: and its step bounds
PROBE_WORK = 2_000_000
PROBE_STEPS = (2, 1024)
#: a probe is repeated this many times per kernel, in turns; the mean run counts (under contention
#: the typical run is slow, while the fastest may have missed the other process)
PROBE_REPEATS = 2
#: run this many times the last probe's wall time before probing again
REPROBE_FACTOR = 20.0


def _scratch(value):
    """A deep copy of a kernel argument (arrays, and tuples of them) for a probe run."""
    if isinstance(value, tuple):
        return tuple(_scratch(v) for v in value)
    return value.copy() if isinstance(value, np.ndarray) else value


class KernelChooser:
    """Picks the faster of a simulation's serial and parallel step kernels by timing both
    (module docstring, "Threads and threading layers").

    :meth:`pick` returns the kernel to run, probing first when one is due; :meth:`ran` books the
    seconds a run took. ``probes`` lists each probe as ``(serial_s, parallel_s, steps)``: the
    mean of ``PROBE_REPEATS`` runs of ``steps`` steps on a copy of the state.
    """

    def __init__(self, reprobe_factor: float = REPROBE_FACTOR):
        self.reprobe_factor = float(reprobe_factor)
        self.use_parallel = True
        self.probes: list[tuple[float, float, int]] = []
        self._until_probe = 0.0  # seconds of running left before the next probe
        self._warm = False

    def pick(self, sim, serial, parallel):
        """The kernel for ``sim``'s next run: ``parallel`` or ``serial``, whichever was faster at
        the last probe (run now when due; the simulation's own state is not touched)."""
        if self._until_probe <= 0.0:
            self._probe(sim, serial, parallel)
        return parallel if self.use_parallel else serial

    def ran(self, seconds: float) -> None:
        """Book ``seconds`` of running towards the next probe."""
        self._until_probe -= seconds

    def _probe(self, sim, serial, parallel) -> None:
        t0 = time.perf_counter()
        steps = int(min(max(math.ceil(PROBE_WORK / max(sim.n, 1)), PROBE_STEPS[0]), PROBE_STEPS[1]))
        args = sim.kernel_args(steps)
        copies = {k: _scratch(args) for k in (serial, parallel)}
        info = np.zeros(4, dtype=np.int64)
        mean = {serial: 0.0, parallel: 0.0}
        if not self._warm:  # one step each first: a compile or cache load is not timed
            for k in (serial, parallel):
                k(*_scratch(sim.kernel_args(1)), info)
            self._warm = True
        for _ in range(PROBE_REPEATS):
            for k in (serial, parallel):
                start = time.perf_counter()
                k(*copies[k], info)
                done = int(info[0])
                mean[k] += (time.perf_counter() - start) * steps / done / PROBE_REPEATS if done > 0 else math.inf
        if math.isfinite(mean[serial]) and math.isfinite(mean[parallel]):
            self.use_parallel = mean[parallel] < mean[serial]
            self.probes.append((mean[serial], mean[parallel], steps))
        self._until_probe = self.reprobe_factor * (time.perf_counter() - t0)
