"""Specimen generation (seed section 3.2) and reproducibility: the same seed gives the same bits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from naive import naive_pairs

from dem_lab.core import Material, Simulation
from dem_lab.specimen import AREA_FRACTION_SMALL, D_LARGE, D_SMALL, PAPER_E0, Specimen


def test_specimen_matches_the_paper_recipe(small_specimen):
    """Void ratio e0 = 0.262, 5 and 9 mm discs mixed 3:2 by area (within one disc), box aspect 2,
    every disc inside the walls and overlaps below the generation tolerance (naive O(N^2) check)."""
    spec = small_specimen
    assert spec.void_ratio == pytest.approx(PAPER_E0, rel=1e-9)
    assert set(np.round(2 * spec.radius, 12)) == {D_SMALL, D_LARGE}
    a_small = np.sum(math.pi * spec.radius[spec.radius < 3e-3] ** 2)
    assert abs(a_small / spec.solid_area - AREA_FRACTION_SMALL) < math.pi * (D_LARGE / 2) ** 2 / spec.solid_area
    w = spec.wall_pos
    assert (w[3] - w[2]) / (w[1] - w[0]) == pytest.approx(2.0)
    assert np.all(spec.pos - spec.radius[:, None] >= w[[0, 2]] - 1e-4 * spec.radius.min())
    assert np.all(spec.pos + spec.radius[:, None] <= w[[1, 3]] + 1e-4 * spec.radius.min())
    worst = max((spec.radius[i] + spec.radius[j] - np.linalg.norm(spec.pos[j] - spec.pos[i])
                 for i, j in naive_pairs(spec.pos, spec.radius, 0.0)), default=0.0)
    assert worst < spec.info["relax_tol"] * spec.radius.min()
    assert spec.mean_radius == pytest.approx(3.5e-3)


def test_same_seed_same_specimen_bit_for_bit():
    """``Specimen.generate(n, seed)`` is a pure function of its arguments; another seed differs."""
    a = Specimen.generate(n=150, seed=5)
    b = Specimen.generate(n=150, seed=5)
    c = Specimen.generate(n=150, seed=6)
    np.testing.assert_array_equal(a.pos, b.pos)
    np.testing.assert_array_equal(a.radius, b.radius)
    np.testing.assert_array_equal(a.wall_pos, b.wall_pos)
    assert not np.array_equal(a.pos, c.pos)


def test_library_round_trip_is_exact(tmp_path, monkeypatch):
    """A specimen written to and read back from the netCDF library is bit-identical to a fresh one."""
    monkeypatch.setenv("DEM_LAB_SPECIMENS", str(tmp_path))
    first = Specimen.paper(n=150, seed=5)  # generates and stores
    assert len(list(tmp_path.glob("*.nc"))) == 1
    again = Specimen.paper(n=150, seed=5)  # loads
    fresh = Specimen.generate(n=150, seed=5)
    for s in (first, again):
        np.testing.assert_array_equal(s.pos, fresh.pos)
        np.testing.assert_array_equal(s.radius, fresh.radius)
        np.testing.assert_array_equal(s.wall_pos, fresh.wall_pos)
    assert again.info["seed"] == 5 and again.info["protocol"] == fresh.info["protocol"]


def test_same_state_same_simulation_bit_for_bit(small_specimen):
    """Two Simulations from the same specimen, run the same way (compression, adhesion, many
    rebuilds), end in bit-identical states: positions, velocities, spins and the contact table."""
    spec = small_specimen

    def run():
        sim = Simulation(spec.pos, spec.radius, spec.wall_pos, material=Material(), p_s=5.0, skin=2e-4)
        sim.wall_vel[:] = [0.05, -0.05, 0.1, -0.1]
        sim.run(6000)
        sim.wall_vel[:] = 0.0
        sim.run(2000)
        return sim

    a, b = run(), run()
    assert a.rebuilds > 5
    for name in ("pos", "vel", "omega", "wall_pos", "force", "torque", "wall_load"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    for name, arr in a.contacts.arrays().items():
        np.testing.assert_array_equal(arr, b.contacts.arrays()[name])


@pytest.mark.parametrize("kw, match", [
    ({"n": 1}, r"n = 1 discs: must be an integer in \[80, "),
    ({"n": 10.5}, r"n = 10.5"),
    ({"e0": 0.1}, r"e0 = 0.1: must be a number in \(0.15, 2\)"),
    ({"area_fraction_small": 1.0}, r"area_fraction_small = 1.0.*\(0, 1\)"),
    ({"d_small": -5e-3}, r"d_small = -0.005"),
])
def test_generate_rejects_bad_recipe(kw, match):
    """Impossible recipes raise ``ValueError`` naming the value and the allowed range."""
    with pytest.raises(ValueError, match=match):
        Specimen.generate(**{"n": 80, **kw})
