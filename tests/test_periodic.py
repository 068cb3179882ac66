"""The periodic cell of the core (``core.periodic``): minimum image, the Verlet list, the homogeneous
deformation, and the step kernel against a plain reference.

Scene of the kernel tests: a random 300-disc periodic assembly relaxed free of overlaps (seed 3,
paper grading, e0 = 0.262: :func:`periodic_assembly`), Table I, ``P_s = 5 N``, compressed by the
cell (``L = -10 I`` 1/s) for 15 000 steps until it carries contacts, then stepped 3 000 more steps
under a velocity gradient with normal, shear and spin parts (so the cell deforms, Verlet rebuilds
are forced by the deformation too, and discs cross the cell's edges).

Tolerances: the kernel on one range, on 2-7 ranges, on any thread count and in the batch, against
the plain reference ``naive.run_steps_periodic_reference`` (a new list at every step): **bit for
bit**; momentum without walls: conserved to round-off (1e-12 of the sum of |m v|); a contact
stored across the cell's edge against the same contact stored inside: equal to round-off (1e-9
relative) at every step; a contact-free cell stretched and returned: positions back to 1e-12 of
the cell's size; the cell's Love-Weber stress of a compressed lattice: the analytic value to 1e-6.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from naive import naive_cell_love_weber, naive_minimum_image, naive_periodic_pairs, run_steps_periodic_reference

from dem_lab.core import Material, PeriodicSimulation, SimulationError, periodic, threads
from dem_lab.core.batch import step_batch
from dem_lab.core.packing import relax_overlaps
from dem_lab.core.state import ContactTable

POOL = numba.config.NUMBA_NUM_THREADS
GRAD = np.array([[-40.0, 15.0], [5.0, 20.0]])  # 1/s: compression, extension, shear and spin
STATE = ("pos", "vel", "omega", "force", "torque", "cell_h")


def periodic_assembly(n, seed, e0=0.262):
    """A random assembly of the paper's grading (5 and 9 mm discs, 3:2 by area) relaxed free of overlaps
    in a square periodic cell sized for the void ratio ``e0``: ``(pos, radius, h)``."""
    rng = np.random.default_rng(seed)
    n_large = round(n / (1 + 1.5 * (9 / 5) ** 2))
    radius = np.concatenate([np.full(n - n_large, 2.5e-3), np.full(n_large, 4.5e-3)])
    rng.shuffle(radius)
    side = math.sqrt((1 + e0) * np.sum(np.pi * radius**2))
    h = np.diag([side, side])
    pos = rng.uniform(0.0, side, (n, 2))
    _, worst = relax_overlaps(pos, radius, np.zeros(4), 1e-4, 200_000, 2.5e-3, h)
    assert worst < 1e-4
    return pos, radius, h


def _frame(h, dt=1e-7):
    return periodic.new_frame(np.asarray(h, dtype=float), np.zeros((2, 2)), dt, 0.01)


def test_minimum_image_is_the_nearest_image():
    """``minimum_image`` against the brute-force nearest of 49 images, for rectangular and sheared cells
    and differences up to two cells long."""
    rng = np.random.default_rng(1)
    for h in (np.diag([0.1, 0.07]), np.array([[0.1, 0.02], [0.0, 0.09]]), np.array([[0.08, -0.015], [0.01, 0.1]])):
        frame = _frame(h)
        width = min(periodic.cell_widths(h))
        for _ in range(300):
            d = h @ rng.uniform(-2.0, 2.0, 2)
            got = np.array(periodic.minimum_image(frame, d[0], d[1]))
            want = naive_minimum_image(d, h)
            if np.linalg.norm(want) < width / 3:  # the cells of dem-lab: pairs reach less than a third
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)
            # whatever the length, the result is an image of d
            k = np.linalg.solve(h, got - d)
            np.testing.assert_allclose(k, np.round(k), atol=1e-9)


def test_expm2_is_the_matrix_exponential():
    """``expm2`` against the Taylor series of ``exp(M)`` (and ``exp`` of the entries for a diagonal)."""
    rng = np.random.default_rng(2)
    for m in [np.diag([0.3, -0.2]), np.array([[0.1, 0.4], [-0.3, 0.2]]), np.array([[0.1, 0.4], [0.3, -0.2]]),
              np.array([[0.0, 1e-3], [0.0, 0.0]]), *rng.normal(0, 0.5, (5, 2, 2))]:
        series, term = np.eye(2), np.eye(2)
        for k in range(1, 40):
            term = term @ m / k
            series = series + term
        np.testing.assert_allclose(np.array(periodic.expm2(*m.ravel())).reshape(2, 2), series, rtol=1e-13,
                                   atol=1e-15)
    assert periodic.expm2(0.3, 0.0, 0.0, -0.2) == (math.exp(0.3), 0.0, 0.0, math.exp(-0.2))


@pytest.mark.parametrize("shear", [0.0, 0.015])
@pytest.mark.parametrize("skin", [0.0, 5e-4, 2e-3])
def test_build_pairs_equals_the_naive_search(make_random_assembly, shear, skin):
    """The cell list by minimum image against the O(N^2) search over images, on centres anywhere (inside
    the cell and up to a cell away), rectangular and sheared cells."""
    pos, radius, box = make_random_assembly(n=250, seed=4)
    side = box[1]
    h = np.array([[side, shear], [0.0, 0.9 * side]])
    pos = pos + np.random.default_rng(5).integers(-1, 2, pos.shape) * side  # some centres outside the cell
    cap = 20 * len(radius)
    out_i, out_j = np.empty(cap, np.int64), np.empty(cap, np.int64)
    k = periodic.build_pairs(pos, radius, skin, h, out_i, out_j)
    assert k > 0
    want = naive_periodic_pairs(pos, radius, skin, h)
    assert list(zip(out_i[:k].tolist(), out_j[:k].tolist(), strict=True)) == want
    across = [(i, j) for i, j in want if np.linalg.norm(pos[j] - pos[i]) > 2 * radius.max() + skin]
    assert across  # pairs that meet only through an image


def test_build_pairs_refuses_a_cell_narrower_than_three_reaches():
    radius = np.full(4, 2.5e-3)
    pos = np.array([[0.001, 0.001], [0.006, 0.001], [0.001, 0.006], [0.006, 0.006]])
    out = np.empty(64, np.int64)
    assert periodic.build_pairs(pos, radius, 1e-4, np.diag([3 * 5.1e-3 - 1e-5, 0.02]), out, out.copy()) == -1
    assert periodic.build_pairs(pos, radius, 1e-4, np.diag([3 * 5.1e-3 + 1e-5, 0.02]), out, out.copy()) >= 0
    with pytest.raises(ValueError, match="wide"):
        PeriodicSimulation(pos, radius, (0.015, 0.02))


def test_a_shrinking_cell_stops_with_an_error_once_it_is_too_small():
    radius = np.full(4, 1e-3)
    pos = np.array([[2e-3, 2e-3], [8e-3, 2e-3], [2e-3, 8e-3], [8e-3, 8e-3]])
    sim = PeriodicSimulation(pos, radius, (1.2e-2, 1.2e-2), dt=5e-8)
    sim.cell_grad[:] = np.diag([-6000.0, 0.0])
    with pytest.raises(SimulationError, match="pair reaches"):
        sim.run(10_000)
    # found at the Verlet build that follows, within the deformation a list allows (< skin / reach)
    width = min(periodic.cell_widths(sim.cell_h))
    assert periodic.MIN_CELLS * sim.reach * (1 - sim.skin / sim.reach) < width < periodic.MIN_CELLS * sim.reach


@pytest.fixture(scope="module")
def scene():
    """Factory: a fresh PeriodicSimulation of the compressed 300-disc scene under ``GRAD``."""
    sim = PeriodicSimulation(*periodic_assembly(300, 3), dt=2e-7, p_s=5.0)
    sim.cell_grad[:] = -10.0 * np.eye(2)
    sim.run(15_000)
    assert 2 * len(sim.active_pairs()) / sim.n > 3.0

    def make(threads=None, capacity=None):
        table = ContactTable.from_arrays(sim.n, sim.contacts.arrays())
        if capacity is not None:
            table = ContactTable(sim.n, capacity=capacity)
        out = PeriodicSimulation(sim.pos, sim.radius, sim.cell_h, Material(), dt=sim.dt, p_s=sim.p_s, vel=sim.vel,
                                 omega=sim.omega, contacts=table, threads=threads)
        out.needs_build = capacity is not None
        out.cell_h_ref[:] = sim.cell_h_ref
        out.pos_ref[:] = sim.pos_ref
        out.cell_grad[:] = GRAD
        return out

    return make


def _touching_history(sim):
    k = sim.active_pairs()
    c = sim.contacts
    return {(int(c.pair_i[q]), int(c.pair_j[q])): (c.pair_fs[q], c.pair_fn[q], c.pair_ft[q]) for q in k}


def _assert_same(a, b):
    for name in STATE:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert _touching_history(a) == _touching_history(b)
    assert a.step_count == b.step_count


def _run(sim, chunks=(1000, 1500, 500), kernel=None):
    for n in chunks:
        sim.run(n) if kernel is None else sim.run_with(kernel, n)
    return sim


def test_kernel_equals_the_plain_reference_bit_for_bit(scene):
    ref = _run(scene(), kernel=run_steps_periodic_reference)
    ours = _run(scene())
    _assert_same(ref, ours)
    assert ref.rebuilds == 3000 and 3 < ours.rebuilds < 300
    s = ours.pos @ np.linalg.inv(ours.cell_h).T
    assert np.any((s < 0) | (s >= 1))  # some centres have crossed an edge
    c = ours.contacts
    act = ours.active_pairs()
    raw = np.linalg.norm(ours.pos[c.pair_j[act]] - ours.pos[c.pair_i[act]], axis=1)
    assert np.sum(raw > ours.reach) > 5  # contacts through an image


@pytest.mark.parametrize("n_ranges", [2, 3, 4, 7])
def test_any_number_of_disc_ranges_equals_one_range_bit_for_bit(scene, n_ranges):
    from dem_lab.core.stepping import run_steps

    _assert_same(_run(scene()), _run(scene(), kernel=lambda *args: run_steps(*args, n_ranges)))


@pytest.mark.skipif(POOL < 2, reason="needs NUMBA_NUM_THREADS >= 2")
def test_threads_equal_one_thread_bit_for_bit(scene):
    one = _run(scene(threads=1))
    for n in range(2, POOL + 1):
        _assert_same(one, _run(scene(threads=n)))


def test_batch_equals_one_by_one_and_grows_the_table(scene):
    seq = [scene(), scene(capacity=40)]
    bat = [scene(), scene(capacity=40)]
    for n in (700, 1300):
        for s in seq:
            s.run(n)
        with threads(min(2, POOL)):
            assert step_batch(bat, [n, n]) == [None, None]
    for a, b in zip(seq, bat, strict=True):
        _assert_same(a, b)
    assert bat[1].contacts.capacity > 40


def test_momentum_is_conserved_without_walls():
    """Total momentum of the fluctuation (``sum m v'``) over a colliding, bonded, deforming assembly:
    the pair forces are equal and opposite and nothing else acts."""
    rng = np.random.default_rng(3)
    sim = PeriodicSimulation(*periodic_assembly(200, 2), dt=2e-7, p_s=20.0, vel=rng.normal(0, 0.05, (200, 2)),
                             omega=rng.normal(0, 5.0, 200))
    sim.cell_grad[:] = GRAD
    momentum = (sim.mass[:, None] * sim.vel).sum(axis=0)
    scale = np.abs(sim.mass[:, None] * sim.vel).sum()
    seen = 0
    for _ in range(10):
        sim.run(500)
        seen += len(sim.active_pairs())
        np.testing.assert_allclose((sim.mass[:, None] * sim.vel).sum(axis=0), momentum, rtol=0, atol=1e-12 * scale)
    assert seen > 100 and sim.rebuilds > 2


def _bonded_pair(offset_j, drift, cell=0.06):
    """Two bonded 2.5/4.5 mm discs sliding on each other, drifting at ``drift`` (m/s); disc j stored at
    ``x_i + d + offset_j`` (m: a cell vector stores it on the other side of the cell)."""
    r = np.array([2.5e-3, 4.5e-3])
    n = np.array([math.cos(0.4), math.sin(0.4)])
    d = (7e-3 - 5e-8) * n  # held by the adhesion
    xi = np.array([cell - 1e-3, cell - 1e-3])  # near the corner: the pair reaches across both edges
    pos = np.array([xi, xi + d + offset_j])
    vel = np.array([drift, drift + 0.02 * np.array([-n[1], n[0]])])  # sliding
    return PeriodicSimulation(pos, r, (cell, cell), dt=2e-7, p_s=5.0, vel=vel, omega=np.array([3.0, -2.0]),
                              skin=2e-4)


def test_a_contact_across_the_edges_keeps_its_history():
    """The same bonded, sliding contact stored three ways - both discs inside, disc j stored a cell
    away on the other side (its pair reaches across two edges), and drifting so that disc i crosses
    the corner of the cell - under a deforming cell: the same forces, history and relative motion
    at every step (to round-off), the pair never lost from the list, its history carried across the
    Verlet rebuilds."""
    cell = 0.06
    inside = _bonded_pair(np.zeros(2), np.zeros(2), cell)
    inside.pos -= 0.02  # the pair well inside the cell
    across = _bonded_pair(np.array([-cell, -cell]), np.zeros(2), cell)
    drifting = _bonded_pair(np.array([-cell, 0.0]), np.array([4.0, 3.0]), cell)
    sims = (inside, across, drifting)
    for s in sims:
        s.cell_grad[:] = [[-0.05, 0.02], [0.0, 0.03]]
    springs = []
    for _ in range(60):
        for s in sims:
            s.run(50)
        rows = []
        for s in sims:
            assert list(s.active_pairs()) == [0]
            d = s.branch_vectors(np.array([0]), np.array([1]))[0]
            c = s.contacts
            rows.append([c.pair_fs[0], c.pair_fn[0], c.pair_ft[0], *d, *(s.vel[1] - s.vel[0]), *s.omega])
        rows = np.array(rows)
        for other in rows[1:]:
            np.testing.assert_allclose(other, rows[0], rtol=1e-9, atol=1e-12 * np.abs(rows[0]).max())
        springs.append(rows[0, 0])
    assert min(abs(v) for v in springs) > 0.0  # the history never reset
    s_i = drifting.pos[0] @ np.linalg.inv(drifting.cell_h).T
    assert np.all(s_i > 1.0)  # disc i has crossed the corner (its centre is stored beyond both edges)
    assert drifting.rebuilds > 3


def test_a_cell_stretched_and_returned_gives_the_same_state():
    """Discs without contacts follow the homogeneous deformation exactly: their reduced coordinates stay
    put while the cell stretches, shears and rotates, and a cell stretched and returned (the opposite
    gradient for as long) gives back the positions and the shape."""
    rng = np.random.default_rng(6)
    h0 = np.diag([0.1, 0.08])
    s0 = rng.uniform(0, 1, (15, 2))
    pos0 = s0 @ h0.T
    radius = np.full(15, 1e-3)
    assert len(PeriodicSimulation(pos0, radius, h0, dt=5e-8).active_pairs()) == 0
    for grad in (np.diag([120.0, -80.0]), np.array([[40.0, 100.0], [-20.0, 16.0]])):
        sim = PeriodicSimulation(pos0, radius, h0, dt=5e-8)
        sim.cell_grad[:] = grad
        sim.run(5000)
        assert abs(np.linalg.det(sim.cell_h) / np.linalg.det(h0) - math.exp(np.trace(grad) * 2.5e-4)) < 1e-12
        np.testing.assert_allclose(sim.pos @ np.linalg.inv(sim.cell_h).T, s0, rtol=0, atol=1e-13)
        sim.cell_grad[:] = -grad
        sim.run(5000)
        np.testing.assert_allclose(sim.cell_h, h0, rtol=0, atol=1e-12 * 0.1)
        np.testing.assert_allclose(sim.pos, pos0, rtol=0, atol=1e-12 * 0.1)
        assert np.all(sim.vel == 0.0) and np.all(sim.omega == 0.0)


def test_the_verlet_list_is_rebuilt_as_the_cell_deforms():
    """Discs at rest in the flow move exactly with it, so only the deformation can spoil the list: it is
    rebuilt once ``|M - I| (2 r_max + skin)`` reaches the skin (``M = diag(e^x, e^-x)`` the deformation
    since the last build, ``x`` growing by 1e-4 a step): counted here step by step."""
    pos = np.array([[0.01, 0.01], [0.03, 0.01], [0.01, 0.03], [0.03, 0.03]])
    sim = PeriodicSimulation(pos, np.full(4, 1e-3), (0.04, 0.04), dt=5e-8)
    sim.run(1)
    assert sim.rebuilds == 1
    sim.cell_grad[:] = np.diag([2000.0, -2000.0])
    sim.run(5000)
    expected, x = 0, 0.0
    for _ in range(5000):
        x += 2000.0 * 5e-8
        if math.hypot(math.exp(x) - 1, math.exp(-x) - 1) * sim.reach >= sim.skin:
            expected, x = expected + 1, 0.0
    assert expected == 7 and sim.rebuilds - 1 == expected
    assert np.all(sim.vel == 0)


def test_state_dict_restores_bit_for_bit(scene):
    a = scene()
    a.run(700)
    b = PeriodicSimulation.from_state(a.state_dict())
    a.run(900)
    b.run(900)
    _assert_same(a, b)
    np.testing.assert_array_equal(a.cell_grad, b.cell_grad)


def test_love_weber_stress_of_a_compressed_lattice_is_the_analytic_one(make_lattice):
    """A triangular lattice of equal discs with overlap ``delta`` filling the cell exactly: every disc has
    six contacts of force ``k_N delta`` (slab stiffness), so the cell's stress is isotropic,
    ``sigma = sqrt(3) k_N delta / (a t)`` with spacing ``a = 2 r - delta``, from the Love-Weber average
    over the cell (``measure.network_sums``, branch vectors by minimum image: a third of the contacts
    reach across the cell's edges) and from the elastic sums the cell's servo reads."""
    from dem_lab.core.measure import cell_frame, elastic_cell_sums, network_sums

    r, delta, nx, ny = 2.5e-3, 1e-6, 8, 8
    pos, radius = make_lattice(nx=nx, ny=ny, r=r, overlap=delta)
    a = 2 * r - delta
    mat = Material()
    sim = PeriodicSimulation(pos, radius, (nx * a, ny * a * math.sqrt(3) / 2), mat, dt=1e-8)
    sim.run(1)
    kn, t = mat.kn_pp * mat.thickness, mat.thickness
    want = math.sqrt(3) * kn * delta / (a * t)
    net = network_sums(sim, 18)
    assert net.n_pp == 3 * sim.n
    area_t = sim.area * t
    np.testing.assert_allclose(-np.array(net.love_weber) / area_t, [want, 0, 0, want], rtol=1e-6, atol=1e-6 * want)
    c = sim.contacts
    lw, across = elastic_cell_sums(sim.pos, sim.radius, c.pair_i, c.pair_j, c.pair_fs, int(c.n_pairs[0]),
                                   mat.pair_law(), cell_frame(sim))
    np.testing.assert_allclose(-lw / area_t, [want, 0, 0, want], rtol=1e-6, atol=1e-6 * want)
    # the pairs a vertical line cuts: 2 per row (one horizontal bond, and one of the two slanted ones
    # per row crosses) - and a horizontal line: 2 per column
    assert tuple(across) == (2 * ny, 2 * nx)


def test_network_sums_use_the_minimum_image(scene):
    """The cell's contact network (coordination, normals, Love-Weber) against numpy with the brute-force
    nearest image (``naive.naive_minimum_image``) on the compressed scene."""
    from dem_lab.core.measure import network_sums

    sim = scene()
    sim.run(200)
    net = network_sums(sim, 18)
    lw, touching = naive_cell_love_weber(sim)
    assert net.n_pp == touching == len(sim.active_pairs())
    np.testing.assert_allclose(net.love_weber, lw.ravel(), rtol=1e-10, atol=1e-12 * np.abs(lw).max())
