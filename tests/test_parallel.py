"""Parallel and batched kernels against the serial reference (``core.parallel``, ``core.batch``).

Scene: a generated 400-disc paper-grading specimen (seed 3), Table I, ``P_s = 5 N``, compressed
by the walls for 20 000 steps (about 700 contacts, coordination 3.5), then stepped 3 000 more
steps with the walls still moving (so Verlet rebuilds and wall contacts are exercised).

Tolerances:

* the step kernel ``stepping.run_steps`` on one thread (``Simulation``'s serial kernel), on any
  number of threads, and on any number of disc ranges (2, 3, 4, also more ranges than threads),
  against the plain reference ``naive.run_steps_reference``: **bit-identical** (each disc's
  forces are summed in the reference's order, and a pair across two ranges is evaluated by both
  owners from the same snapshot; only the wall tests of discs far from the walls are skipped);
* a fixed thread count run to run: **bit-identical**;
* batched kernel against stepping the specimens one by one: **bit-identical** (each specimen is
  stepped by the serial kernel on its own arrays);
* ``threads=n`` with the kernel chooser on (``parallel.KernelChooser``, which times both kernels
  on a copy of the state): **bit-identical** to one thread whichever kernel it picks, and the
  probe leaves the simulation's state untouched.

The kernel tests build their simulations with the chooser off, so that the parallel kernel runs
whatever the load of the machine.
"""

from __future__ import annotations

import time

import numba
import numpy as np
import pytest
from naive import run_steps_reference

from dem_lab.cell.batch import advance_all
from dem_lab.core import Material, Simulation, SimulationError, threads
from dem_lab.core.batch import step_batch
from dem_lab.core.state import ContactTable

STEPS = 3000
POOL = numba.config.NUMBA_NUM_THREADS
needs_two = pytest.mark.skipif(POOL < 2, reason="needs NUMBA_NUM_THREADS >= 2")
STATE = ("pos", "vel", "omega", "force", "torque", "wall_pos", "wall_load", "wall_shear", "wall_contacts",
         "wall_load_mean")
TABLE = ("pair_i", "pair_j", "pair_fs", "pair_fn", "pair_ft")


def _inward(wall_pos, speed=0.2):
    w = np.asarray(wall_pos)
    return speed * np.array([1.0, -1.0, 1.0, -1.0]) * np.r_[[w[1] - w[0]] * 2, [w[3] - w[2]] * 2] / (w[3] - w[2])


@pytest.fixture(scope="module")
def compressed():
    """Factory: a fresh Simulation of the compressed 400-disc scene, walls moving inwards."""
    from dem_lab.specimen import Specimen

    spec = Specimen.generate(n=400, seed=3)
    sim = Simulation(spec.pos, spec.radius, spec.wall_pos, dt=2e-7, p_s=5.0)
    sim.wall_vel[:] = _inward(spec.wall_pos)
    sim.run(20_000)
    assert len(sim.active_pairs()) > 600

    def make(threads=None, capacity=None, adapt=False):
        table = ContactTable.from_arrays(sim.n, sim.contacts.arrays())
        if capacity is not None:
            table = ContactTable(sim.n, capacity=capacity)
        out = Simulation(sim.pos, sim.radius, sim.wall_pos, Material(), dt=sim.dt, p_s=sim.p_s, vel=sim.vel,
                         omega=sim.omega, contacts=table, threads=threads)
        out.needs_build = capacity is not None
        out.wall_vel[:] = sim.wall_vel
        out.adapt_threads = adapt  # off: the parallel kernel itself runs (the tests of it)
        return out

    return make


def _assert_same(a, b):
    for name in STATE:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    k = int(a.contacts.n_pairs[0])
    assert k == int(b.contacts.n_pairs[0])
    for name in TABLE:
        np.testing.assert_array_equal(getattr(a.contacts, name)[:k], getattr(b.contacts, name)[:k], err_msg=name)
    for name in ("wall_fs", "wall_fn", "wall_ft"):
        np.testing.assert_array_equal(getattr(a.contacts, name), getattr(b.contacts, name), err_msg=name)
    assert (a.step_count, a.rebuilds) == (b.step_count, b.rebuilds)


def _run(sim, chunks=(1000, 1500, 500)):
    for n in chunks:
        sim.run(n)
    return sim


def _run_reference(sim, chunks=(1000, 1500, 500), kernel=run_steps_reference):
    """``_run`` with ``kernel`` (default the reference ``naive.run_steps_reference``) in place of
    ``Simulation.run``'s."""
    for n in chunks:
        sim.run_with(kernel, n)
    return sim


def test_serial_and_one_thread_kernels_equal_the_reference(compressed):
    ref = _run_reference(compressed())
    assert ref.rebuilds > 0 and ref.wall_contacts.sum() > 0
    _assert_same(ref, _run(compressed()))
    _assert_same(ref, _run(compressed(threads=1)))


@needs_two
def test_threads_equal_one_thread_bit_for_bit(compressed):
    one = _run(compressed(threads=1))
    for n in range(2, POOL + 1):
        _assert_same(one, _run(compressed(threads=n)))


@pytest.mark.parametrize("n_ranges", [2, 3, 4, 7])
def test_any_number_of_disc_ranges_equals_the_reference_bit_for_bit(compressed, n_ranges):
    """The kernel cut into ``n_ranges`` disc ranges (on however many threads the pool has: the
    ranges share no writes, so their order does not matter) against the reference; the scene
    has pairs across every range border."""
    from dem_lab.core.stepping import run_steps

    ref = _run_reference(compressed())
    _assert_same(ref, _run_reference(compressed(), kernel=lambda *args: run_steps(*args, n_ranges)))


@needs_two
def test_bit_identical_run_to_run(compressed):
    _assert_same(_run(compressed(threads=2)), _run(compressed(threads=2)))


def test_parallel_grows_contact_table_like_serial(compressed):
    serial, par = compressed(capacity=40), compressed(threads=min(2, POOL), capacity=40)
    serial.run(500)
    par.run(500)
    assert par.contacts.capacity == serial.contacts.capacity > 40
    _assert_same(serial, par)


def _poison(sim):
    sim.vel[37, 1] = np.nan  # non-finite at the first step


def _throw_left(sim):
    sim.vel[int(np.argmin(sim.pos[:, 0])), 0] = -1e5  # through the left wall in one step


def test_parallel_reports_failures_like_serial(compressed):
    for mutate in (_poison, _throw_left):
        errors = []
        for t in (None, min(2, POOL)):
            sim = compressed(threads=t)
            mutate(sim)
            with pytest.raises(SimulationError) as info:
                sim.run(200)
            errors.append((info.value.step, info.value.particle, str(info.value).split(" at ")[0]))
        assert errors[0] == errors[1]


@needs_two
def test_adaptive_threads_equal_one_thread_bit_for_bit_and_probe(compressed):
    sim = _run(compressed(threads=2, adapt=True))
    _assert_same(_run(compressed(threads=1)), sim)
    serial_s, parallel_s, steps = sim.chooser.probes[-1]
    assert sim.chooser.use_parallel == (parallel_s < serial_s)
    assert serial_s > 0 and parallel_s > 0 and steps >= 2


def _slowed(kernel, seconds):
    def slow(*args):
        time.sleep(seconds)
        kernel(*args)
    return slow


def test_chooser_picks_the_faster_kernel_leaves_the_state_alone_and_probes_again_when_due(compressed):
    from dem_lab.core.parallel import KernelChooser
    from dem_lab.core.simulation import serial_kernel

    sim = compressed()
    before = compressed()
    chooser = KernelChooser(reprobe_factor=3.0)
    slow = _slowed(serial_kernel, 0.05)
    assert chooser.pick(sim, serial_kernel, slow) is serial_kernel  # the "parallel" one is slower
    assert not chooser.use_parallel and len(chooser.probes) == 1
    serial_s, parallel_s, _ = chooser.probes[0]
    assert parallel_s > serial_s
    _assert_same(before, sim)  # probes run on copies
    assert chooser.pick(sim, serial_kernel, slow) is serial_kernel and len(chooser.probes) == 1  # not due yet
    chooser.ran(3.0 * 10 * (serial_s + parallel_s))  # more than the probe's wall time x reprobe_factor
    assert chooser.pick(sim, slow, serial_kernel) is serial_kernel  # now the "parallel" one is faster
    assert chooser.use_parallel and len(chooser.probes) == 2


def test_thread_context_manager_restores():
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        with threads(POOL):
            assert numba.get_num_threads() == POOL
        assert numba.get_num_threads() == 1
        with pytest.raises(RuntimeError), threads(POOL):
            raise RuntimeError("inside")
        assert numba.get_num_threads() == 1
        with threads(None):
            assert numba.get_num_threads() == 1
    finally:
        numba.set_num_threads(before)
    for bad in (0, POOL + 1, 1.5, True):
        with pytest.raises(ValueError, match="threads"):
            with threads(bad):
                pass
        with pytest.raises(ValueError, match="threads"):
            Simulation([[0.0, 0.0]], [2.5e-3], [-1.0, 1.0, -1.0, 1.0], threads=bad)


def _batch_scene(compressed):
    from dem_lab.specimen import Specimen

    out = [compressed(), compressed(capacity=40)]  # the second one overflows its table
    spec = Specimen.generate(n=150, seed=1)
    out.append(Simulation(spec.pos, spec.radius, spec.wall_pos, p_s=20.0, local_damping=0.1))
    out[-1].wall_vel[:] = _inward(spec.wall_pos, 0.5)
    return out


def test_batch_equals_one_by_one(compressed):
    seq, bat = _batch_scene(compressed), _batch_scene(compressed)
    for n in (700, 1300):
        for s in seq:
            s.run(n)
        with threads(min(2, POOL)):
            assert step_batch(bat, [n] * len(bat)) == [None] * len(bat)
    for a, b in zip(seq, bat, strict=True):
        _assert_same(a, b)
        np.testing.assert_array_equal(a.wall_load_mean, b.wall_load_mean)
        assert a.contacts.capacity == b.contacts.capacity


def test_advance_all_reports_each_failure(compressed):
    def scene():
        out = _batch_scene(compressed)
        _poison(out[0])
        _throw_left(out[2])
        return out

    seq, bat = scene(), scene()
    expected = []
    for s in seq:
        try:
            s.run(400)
            expected.append(None)
        except SimulationError as exc:
            expected.append((exc.step, exc.particle, str(exc)))
    with threads(min(2, POOL)):
        got = advance_all(bat, [400] * len(bat))
    assert [None if e is None else (e.step, e.particle, str(e)) for e in got] == expected
    assert expected[0] is not None and expected[1] is None and expected[2] is not None
    _assert_same(seq[1], bat[1])


def test_batchable_only_for_serial_kernel_simulations(compressed):
    from dem_lab.core.batch import batchable

    a, b = compressed(), compressed(threads=1)
    assert batchable([a, b])
    assert not batchable([a, a])
    if POOL >= 2:
        assert not batchable([a, compressed(threads=2)])


def test_specimens_are_numbered_in_spatial_order_which_brings_neighbours_close(compressed):
    """``Specimen.generate`` numbers discs by ``spatial_order`` (protocol step 5): re-sorting is the
    identity, and contact partners are far closer in index than under a random numbering."""
    from dem_lab.core.neighbours import spatial_order
    from dem_lab.specimen import Specimen

    spec = Specimen.generate(n=400, seed=3)
    np.testing.assert_array_equal(spatial_order(spec.pos, spec.radius), np.arange(spec.n))
    sim = compressed()
    k = int(sim.contacts.n_pairs[0])
    i, j = sim.contacts.pair_i[:k], sim.contacts.pair_j[:k]
    new = np.random.default_rng(0).permutation(sim.n)
    assert np.mean(np.abs(i - j)) < 0.2 * np.mean(np.abs(new[i] - new[j]))


@pytest.mark.parametrize("n_ranges", [1, 2, 3, 5])
def test_partition_equals_the_naive_cut_and_lists(compressed, n_ranges):
    """``partition`` against naive numpy: ranges tile the discs in order, each holds the pairs whose
    first disc it owns, the cut is its first pair reaching beyond it, the incoming lists hold
    exactly the pairs from an earlier range (in list order), the halo exactly their discs, and
    the work (pairs + ``DISC_COST`` per disc) of the ranges is balanced to within one disc's pairs."""
    from dem_lab.core.parallel import DISC_COST, partition

    c = compressed().contacts
    k, n = int(c.n_pairs[0]), 400
    pi, pj = c.pair_i[:k], c.pair_j[:k]
    disc_lo, pair_lo, inc_start = (np.zeros(n_ranges + 1, dtype=np.int64) for _ in range(3))
    pair_cut = np.zeros(n_ranges, dtype=np.int64)
    inc_idx, halo = np.zeros(c.capacity, dtype=np.int64), np.zeros(n, dtype=np.int64)
    n_halo = partition(c.pair_i, c.pair_j, k, n, disc_lo, pair_lo, pair_cut, inc_start, inc_idx, halo)
    assert disc_lo[0] == 0 and disc_lo[-1] == n and np.all(np.diff(disc_lo) >= 0)
    owner = np.searchsorted(disc_lo, np.arange(n), side="right") - 1
    np.testing.assert_array_equal(pair_lo, np.searchsorted(pi, disc_lo))
    crossing = np.flatnonzero(owner[pi] != owner[pj])
    for t in range(n_ranges):
        want = crossing[owner[pj[crossing]] == t]
        np.testing.assert_array_equal(inc_idx[inc_start[t]:inc_start[t + 1]], want)
        leaving = crossing[owner[pi[crossing]] == t]
        assert pair_cut[t] == (leaving.min() if len(leaving) else pair_lo[t + 1])
    assert sorted(halo[:n_halo]) == sorted(set(pi[crossing]) | set(pj[crossing]))
    work = np.bincount(owner[pi], minlength=n_ranges) + DISC_COST * np.bincount(owner, minlength=n_ranges)
    assert work.max() - work.min() <= 2 * (np.bincount(pi, minlength=n).max() + DISC_COST)
    if n_ranges > 1:
        assert 0 < len(crossing) < 0.25 * k  # spatial numbering: few pairs cross a border (random: most)


def test_thread_count_uses_a_thread_only_for_enough_work():
    """The batch takes one thread per ``MIN_WORK_PER_THREAD`` particle-steps of a request, capped by
    the specimens and the pool: the vector env's 8 x 150-disc x 20-step requests stay on one thread
    (where the batch ran at 0.75x of one after another on 2 threads), 8 x 800 x 20 take two."""
    from dem_lab.core.batch import MIN_WORK_PER_THREAD, thread_count

    with threads(min(2, POOL)):
        assert thread_count(8 * 150 * 20, 8) == 1
        assert thread_count(MIN_WORK_PER_THREAD - 1, 8) == 1
        assert thread_count(8 * 800 * 20, 8) == min(2, POOL)
        assert thread_count(10**9, 1) == 1
    with threads(1):
        assert thread_count(10**9, 8) == 1


def test_groups_by_work_splits_every_specimen_once_and_balances_the_work():
    """LPT split of the batch: each index in exactly one group, and the heaviest group exceeds
    the mean by less than the largest single item (Graham's bound for this greedy rule)."""
    from dem_lab.core.batch import groups_by_work

    rng = np.random.default_rng(4)
    for n_items, n_groups in [(8, 2), (7, 3), (3, 4), (12, 2)]:
        work = tuple(int(w) for w in rng.integers(100, 5000, n_items))
        groups = groups_by_work(work, n_groups)
        members = np.sort(np.concatenate(groups))
        np.testing.assert_array_equal(members, np.arange(n_items))
        loads = [sum(work[b] for b in g) for g in groups]
        assert len(groups) == min(n_items, n_groups)
        assert max(loads) - sum(work) / n_groups < max(work)


def test_wall_overlap_sums_equal_the_numpy_expression(compressed):
    """The servo's elastic wall load kernel against the array expression it replaced."""
    from dem_lab.core.measure import wall_overlap_sums
    from dem_lab.core.walls import WALL_AXIS, WALL_SIDE

    sim = compressed()
    overlap = sim.radius[:, None] - WALL_SIDE * (sim.pos[:, WALL_AXIS] - sim.wall_pos)
    expected = np.sum(np.maximum(overlap, 0.0), axis=0)
    assert np.all(expected > 0)  # the compressed specimen touches every wall
    np.testing.assert_allclose(wall_overlap_sums(sim.pos, sim.radius, sim.wall_pos, WALL_AXIS, WALL_SIDE),
                               expected, rtol=1e-12)
