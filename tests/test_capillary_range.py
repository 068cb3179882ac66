"""The capillary-range rupture rule (``Material.capillary_range``, docs/physics.md "Rupture").

* two discs across a gap below the range attract with exactly ``P_s`` along the line of centres,
  and with nothing beyond it, through the whole ``Simulation`` (Verlet list included);
* the fast kernel ``pair_forces`` over the Verlet list of a moving, compressed assembly equals the
  naive O(N^2) contact law (``naive.naive_pair_forces`` over every pair), so the list holds
  every bridged pair;
* with the option on, the serial, threaded, disc-range and batched kernels equal the plain
  reference ``naive.run_steps_reference`` bit for bit, and a saved cell continues bit-identically;
* with ``capillary_range = 0`` a short run equals the code before the option existed (a git
  archive of it, in a subprocess), bit for bit (``validate``: it compiles that code afresh);
* the bound, the error for a range above half the smallest radius, and old files without the
  field (restored with 0).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numba
import numpy as np
import pytest
import xarray as xr
from conftest import R_LARGE, R_SMALL, ROOT, git_archive
from naive import naive_pair_forces, naive_pairs, run_steps_reference
from test_parallel import _assert_same, _inward

from dem_lab import Fidelity, Specimen, TriaxialCell
from dem_lab.bounds import BoundsError
from dem_lab.core import Material, Simulation, threads
from dem_lab.core.batch import step_batch
from dem_lab.core.contact_law import pair_forces
from dem_lab.core.state import ContactTable

RANGE = 1.0e-3     # m: beyond the default skin 0.2 x 2.5 mm = 0.5 mm, so the list must reach further
P_S = 5.0          # N
POOL = numba.config.NUMBA_NUM_THREADS
#: the commit this option was branched from (the seed's rule only)
BEFORE = "ff8c813"


def _two_discs(gap, capillary_range, angle=0.6, p_s=P_S):
    """Two discs at rest, centre line at ``angle`` (rad), surface gap ``gap`` (m), walls far away."""
    d = R_SMALL + R_LARGE + gap
    pos = np.array([[0.0, 0.0], [d * math.cos(angle), d * math.sin(angle)]])
    return Simulation(pos, np.array([R_SMALL, R_LARGE]), [-0.1, 0.1, -0.1, 0.1],
                      Material(capillary_range=capillary_range), dt=2e-7, p_s=p_s)


@pytest.mark.parametrize("fraction", [0.001, 0.3, 0.8, 0.999])
def test_two_discs_within_the_range_attract_with_exactly_ps(fraction):
    sim = _two_discs(fraction * RANGE, RANGE)
    sim.run(1)  # builds the Verlet list
    sim.contacts.pair_fs[0] = 1.0  # a history left from an earlier contact: a bridge resets it
    at = sim.pos.copy()
    sim.run(1)  # sim.force: the contact forces at ``at``
    dx, dy = at[1] - at[0]
    unit = np.array([dx, dy]) / math.hypot(dx, dy)
    np.testing.assert_allclose(sim.force[0], P_S * unit, rtol=1e-13, atol=1e-13 * P_S)
    np.testing.assert_array_equal(sim.force[1], -sim.force[0])
    np.testing.assert_array_equal(sim.torque, [0.0, 0.0])
    c = sim.contacts
    assert int(c.n_pairs[0]) == 1
    assert (c.pair_fn[0], c.pair_ft[0], c.pair_fs[0]) == (0.0, 0.0, 0.0)
    assert sim.active_pairs().size == 0  # a bridge is not a contact


@pytest.mark.parametrize("gap", [RANGE * 1.001, 1.5 * RANGE, RANGE + 0.45e-3])
def test_two_discs_beyond_the_range_feel_nothing(gap):
    sim = _two_discs(gap, RANGE)
    sim.run(1)
    np.testing.assert_array_equal(sim.force, np.zeros((2, 2)))
    np.testing.assert_array_equal(sim.vel, np.zeros((2, 2)))


def test_without_the_range_a_gap_carries_nothing():
    """``capillary_range = 0``: the seed's rule, adhesion only while the discs overlap."""
    for gap in (0.0, 1e-9, 0.3 * RANGE):
        sim = _two_discs(gap, 0.0)
        sim.run(1)
        np.testing.assert_array_equal(sim.force, np.zeros((2, 2)))


def test_bridged_discs_close_with_the_constant_acceleration_of_ps():
    """Two free discs bridged at rest close under ``P_s`` alone: leap-frog with constant force gives
    ``x_n = x_0 + a dt^2 n (n + 1) / 2`` for each disc, ``a = P_s / m`` (until they touch)."""
    gap = 0.5 * RANGE
    sim = _two_discs(gap, RANGE, angle=0.0)
    x0 = sim.pos[:, 0].copy()
    n, dt = 500, sim.dt
    sim.run(n)
    a = P_S / sim.mass * np.array([1.0, -1.0])
    expected = x0 + a * dt * dt * n * (n + 1) / 2
    assert expected[1] - expected[0] > R_SMALL + R_LARGE  # still apart
    np.testing.assert_allclose(sim.pos[:, 0], expected, rtol=0, atol=1e-12)
    assert abs(sim.pos[0, 0] - x0[0]) > 1e-5  # and they did move


# -- the fast kernel against the O(N^2) reference on a moving, compressed assembly -------------------
@pytest.fixture(scope="module")
def bridged():
    """Factory: a fresh Simulation of a 300-disc specimen compressed with bridges on, walls moving in."""
    spec = Specimen.generate(n=300, seed=4)
    material = Material(capillary_range=RANGE)
    sim = Simulation(spec.pos, spec.radius, spec.wall_pos, material, dt=2e-7, p_s=P_S)
    sim.wall_vel[:] = _inward(spec.wall_pos, 0.3)
    sim.run(10_000)

    def make(threads=None, capacity=None):
        table = ContactTable(sim.n, capacity=capacity) if capacity else ContactTable.from_arrays(
            sim.n, sim.contacts.arrays())
        out = Simulation(sim.pos, sim.radius, sim.wall_pos, material, dt=sim.dt, p_s=sim.p_s, vel=sim.vel,
                         omega=sim.omega, contacts=table, threads=threads)
        out.needs_build = capacity is not None
        out.wall_vel[:] = sim.wall_vel
        return out

    return make


def _bridges(sim):
    """Pairs with a surface gap in [0, capillary_range), from every pair (O(N^2))."""
    pairs = np.array(naive_pairs(sim.pos, sim.radius, sim.material.capillary_range))
    gap = np.linalg.norm(sim.pos[pairs[:, 1]] - sim.pos[pairs[:, 0]], axis=1) - sim.radius[pairs].sum(axis=1)
    return pairs[gap >= 0.0]


def test_kernel_on_the_verlet_list_equals_the_naive_law_over_every_pair(bridged):
    sim = bridged()
    material = sim.material
    law = sim.pair_law()
    n_bridged = []
    for _ in range(4):
        sim.run(700)  # rebuilds happen inside these calls (the walls move)
        c = sim.contacts
        k = int(c.n_pairs[0])
        listed = set(zip(c.pair_i[:k].tolist(), c.pair_j[:k].tolist(), strict=True))
        every = naive_pairs(sim.pos, sim.radius, material.capillary_range)
        assert set(every) <= listed
        force, torque = np.zeros((sim.n, 2)), np.zeros(sim.n)
        fs, fn, ft = c.pair_fs[:k].copy(), np.zeros(k), np.zeros(k)
        pair_forces(sim.pos, sim.vel, sim.omega, sim.radius, c.pair_i[:k], c.pair_j[:k], fs, fn, ft, k, law, sim.dt,
                    force, torque)
        history = {(int(i), int(j)): s for i, j, s in zip(c.pair_i[:k], c.pair_j[:k], c.pair_fs[:k], strict=True)}
        f_ref, t_ref, *_ = naive_pair_forces(sim.pos, sim.vel, sim.omega, sim.radius, every,
                                             [history[p] for p in every], law.kn, law.ks, law.etan, law.etas,
                                             law.mu, law.p_s, sim.dt, law.capillary_range)
        scale = np.abs(f_ref).max()
        np.testing.assert_allclose(force, f_ref, rtol=1e-10, atol=1e-11 * scale)
        np.testing.assert_allclose(torque, t_ref, rtol=1e-10, atol=1e-11 * scale * 5e-3)
        n_bridged.append(len(_bridges(sim)))
    assert min(n_bridged) > 50  # the scene has bridges for the comparison to mean anything


def test_network_counts_bridges_apart_and_adds_their_pull_to_the_love_weber_sum(bridged):
    """``measure.network_sums``: the bridges counted from every pair, contacts as without the option,
    and the Love-Weber sum larger by ``sum P_s n (x) (x_j - x_i)`` over the bridges exactly."""
    from dem_lab.core.measure import network_sums

    sim = bridged()
    sim.run(300)
    on = network_sums(sim, 18)
    b = _bridges(sim)
    sim.material = Material()  # the same state seen without bridges
    off = network_sums(sim, 18)
    assert on.n_bridges == len(b) > 50 and off.n_bridges == 0
    assert on.n_pp == off.n_pp
    np.testing.assert_array_equal(on.per_disc, off.per_disc)
    np.testing.assert_array_equal(on.normals, off.normals)
    d = sim.pos[b[:, 1]] - sim.pos[b[:, 0]]
    f = sim.p_s * d / np.linalg.norm(d, axis=1)[:, None]
    pull = np.array([f[:, 0] @ d[:, 0], f[:, 0] @ d[:, 1], f[:, 1] @ d[:, 0], f[:, 1] @ d[:, 1]])
    np.testing.assert_allclose(on.love_weber - off.love_weber, pull, rtol=1e-9, atol=1e-12 * np.abs(pull).max())


def test_the_option_changes_the_run(bridged):
    a, b = bridged(), bridged()
    b.material = Material()  # the same state, the seed's rule
    a.run(500)
    b.run(500)
    assert not np.array_equal(a.pos, b.pos)


# -- serial, threads, disc ranges and batch against the reference, bit for bit ----------------------
def _run(sim, kernel=None, chunks=(800, 1200)):
    for n in chunks:
        sim.run(n) if kernel is None else sim.run_with(kernel, n)
    return sim


def test_every_kernel_equals_the_reference_bit_for_bit_with_bridges(bridged):
    from dem_lab.core.stepping import run_steps

    ref = _run(bridged(), run_steps_reference)
    assert ref.rebuilds > 0 and len(_bridges(ref)) > 50
    _assert_same(ref, _run(bridged()))
    _assert_same(ref, _run(bridged(threads=min(2, POOL))))
    _assert_same(ref, _run(bridged(), lambda *args: run_steps(*args, 3)))
    batch = [bridged(), bridged(capacity=40)]  # the second one overflows its table and grows it
    for n in (800, 1200):
        with threads(min(2, POOL)):
            assert step_batch(batch, [n, n]) == [None, None]
    _assert_same(ref, batch[0])
    _assert_same(_run(bridged(capacity=40)), batch[1])  # a fresh table: the histories start at 0
    assert batch[1].contacts.capacity > 40


def test_a_saved_cell_with_bridges_continues_bit_identically(tmp_path):
    spec = Specimen.generate(n=200, seed=6)
    material = Material(capillary_range=0.5e-3)

    def cell():
        return TriaxialCell(spec, material, Fidelity.quick(stress_tol=0.05), progress=False)

    a = cell()
    a.set_adhesion(5.0)
    a.compress(p=20)
    assert float(a.results.bridges[-1]) > 0.1
    a.save(tmp_path / "run.nc")
    with xr.open_dataset(tmp_path / "run.nc", engine="netcdf4") as ds:
        assert ds.attrs["material_capillary_range"] == 0.5e-3
    b = TriaxialCell.restore(tmp_path / "run.nc", progress=False, threads=min(2, POOL))
    assert b.material.capillary_range == 0.5e-3
    for c in (a, b):
        c.wet(increments=2)
    np.testing.assert_array_equal(a.sim.pos, b.sim.pos)
    xr.testing.assert_identical(a.results, b.results.assign_attrs(threading_layer=a.results.attrs["threading_layer"]))


def test_files_without_the_field_restore_with_zero():
    attrs = Material(capillary_range=0.3e-3).to_attrs()
    assert Material.from_attrs(attrs).capillary_range == 0.3e-3
    del attrs["material_capillary_range"]
    assert Material.from_attrs(attrs) == Material()
    del attrs["material_density"]
    with pytest.raises(KeyError):  # only the fields added later have a default
        Material.from_attrs(attrs)


def test_range_is_bounded_and_checked_against_the_radii():
    with pytest.raises(BoundsError, match=r"capillary_range = -1e-06 m"):
        Material(capillary_range=-1e-6)
    with pytest.raises(BoundsError, match=r"capillary_range = 0.002 m.*\[0, 0.00125\] m"):
        Material(capillary_range=2e-3)
    small = np.array([1e-3, 1e-3])  # half the smallest radius: 0.5 mm
    with pytest.raises(ValueError, match=r"capillary_range = 0.0006 m exceeds half the smallest disc radius"
                                         r" \(0.0005 m\)"):
        Simulation(np.array([[0.0, 0.0], [0.01, 0.0]]), small, [-0.1, 0.1, -0.1, 0.1],
                   Material(capillary_range=0.6e-3))


# -- with the range 0, the code before the option existed, bit for bit ------------------------------
SCENE = """
import numpy as np, sys
from dem_lab.core import Material, Simulation
d = np.load(sys.argv[1])
sim = Simulation(d["pos"], d["radius"], d["wall_pos"], Material(), dt=2e-7, p_s=5.0)
sim.wall_vel[:] = d["wall_vel"]
for n in (1500, 2500):
    sim.run(n)
c = sim.contacts
k = int(c.n_pairs[0])
np.savez(sys.argv[2], pos=sim.pos, vel=sim.vel, omega=sim.omega, force=sim.force, wall_load=sim.wall_load,
         pair_i=c.pair_i[:k], pair_fs=c.pair_fs[:k], pair_fn=c.pair_fn[:k], rebuilds=sim.rebuilds)
"""


@pytest.mark.validate
def test_range_zero_equals_the_code_before_the_option(tmp_path):
    old = git_archive(BEFORE, tmp_path / "before", "dem_lab")
    spec = Specimen.generate(n=250, seed=2)
    np.savez(tmp_path / "scene.npz", pos=spec.pos, radius=spec.radius, wall_pos=spec.wall_pos,
             wall_vel=_inward(spec.wall_pos, 0.3))
    outs = {}
    for name, path in (("before", old), ("after", ROOT)):
        env = dict(os.environ, PYTHONPATH=str(path), NUMBA_CACHE_DIR=str(tmp_path / f"numba_{name}"))
        code = f"import dem_lab\nassert dem_lab.__file__.startswith({str(path)!r})\n" + SCENE
        subprocess.run([sys.executable, "-c", code, str(tmp_path / "scene.npz"), str(tmp_path / f"{name}.npz")],
                       cwd=tmp_path, env=env, check=True)
        outs[name] = np.load(tmp_path / f"{name}.npz")
    assert int(outs["before"]["rebuilds"]) > 0
    for key in outs["before"].files:
        np.testing.assert_array_equal(outs["before"][key], outs["after"][key], err_msg=key)
