"""Neighbour search: the cell-list Verlet list against the naive O(N^2) search, and history transfer."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import R_LARGE, R_SMALL, with_params
from naive import naive_pairs, naive_transfer

from dem_lab.core import Material, Simulation
from dem_lab.core.neighbours import build_pairs, carry_history, match_pairs


def _build(pos, radius, skin, bounds=None, cap=None):
    if bounds is None:
        bounds = (pos[:, 0].min(), pos[:, 1].min(), pos[:, 0].max(), pos[:, 1].max())
    cap = cap or 40 * len(radius)
    out_i, out_j = np.zeros(cap, np.int64), np.zeros(cap, np.int64)
    k = build_pairs(pos, radius, skin, *bounds, out_i, out_j)
    return k, out_i, out_j


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("skin", [0.0, 5e-4, 3e-3])
def test_build_pairs_equals_naive_polydisperse(make_random_assembly, seed, skin):
    """Verlet pairs ``|x_j - x_i| < r_i + r_j + skin`` from the cell list equal the O(N^2) search, in order."""
    pos, radius, _ = make_random_assembly(n=300, seed=seed, r_min=0.5e-3, r_max=6e-3)
    k, out_i, out_j = _build(pos, radius, skin)
    expected = naive_pairs(pos, radius, skin)
    assert len(expected) > 300
    assert list(zip(out_i[:k].tolist(), out_j[:k].tolist(), strict=True)) == expected


def test_build_pairs_with_discs_outside_the_bounds(make_random_assembly):
    """Discs outside the ``lo/hi`` rectangle are clamped into edge cells and still find every neighbour."""
    pos, radius, box = make_random_assembly(n=200, seed=9)
    side = box[1]
    bounds = (0.3 * side, 0.3 * side, 0.6 * side, 0.6 * side)
    k, out_i, out_j = _build(pos, radius, 1e-3, bounds)
    assert list(zip(out_i[:k].tolist(), out_j[:k].tolist(), strict=True)) == naive_pairs(pos, radius, 1e-3)


def test_build_pairs_reports_overflow():
    """A list that does not fit returns the count it needs and holds the first ``capacity`` pairs."""
    rng = np.random.default_rng(2)
    pos = rng.uniform(0, 0.03, (150, 2))
    radius = rng.uniform(1e-3, 3e-3, 150)
    expected = naive_pairs(pos, radius, 0.0)
    cap = len(expected) // 3
    k, out_i, out_j = _build(pos, radius, 0.0, cap=cap)
    assert k == len(expected)
    assert list(zip(out_i.tolist(), out_j.tolist(), strict=True)) == expected[:cap]


@pytest.mark.parametrize("seed", range(3))
def test_carried_history_equals_naive_merge(seed):
    """History follows each pair key ``(i, j)`` into the new sorted list (``match_pairs`` then
    ``carry_history``, as ``rebuild_verlet`` does); new pairs start at zero."""
    rng = np.random.default_rng(seed)
    n = 60
    universe = [(i, j) for i in range(n) for j in range(i + 1, n)]
    old = sorted(universe[k] for k in rng.choice(len(universe), 300, replace=False))
    new = sorted(universe[k] for k in rng.choice(len(universe), 300, replace=False))
    old_fs = rng.normal(size=len(old))
    new_fs = np.concatenate([old_fs, np.full(max(0, len(new) - len(old)), np.nan)])
    oi, oj = (np.array(c, dtype=np.int64) for c in zip(*old, strict=True))
    ni, nj = (np.array(c, dtype=np.int64) for c in zip(*new, strict=True))
    carry_history(new_fs, match_pairs(oi, oj, len(old), ni, nj, len(new), n), len(new))
    new_fs = new_fs[:len(new)]
    expected = naive_transfer(old, old_fs, new)
    assert 0 < np.count_nonzero(expected) < len(new)
    np.testing.assert_array_equal(new_fs, expected)


def test_verlet_contacts_equal_naive_during_long_shaking_run(small_specimen):
    """After many rebuilds in a compress-and-shake run, the contacts seen through the Verlet list
    equal the naive O(N^2) contacts (``|x_j - x_i| < r_i + r_j``) at every checkpoint.

    A deliberately violent run (walls at up to 0.6 m/s, MPa-level dynamic stresses, P_s = 5 N)
    with a thin skin (0.1 mm) so that the list is rebuilt about 200 times in 60 000 steps.
    """
    spec = small_specimen
    sim = Simulation(spec.pos, spec.radius, spec.wall_pos, material=Material(), p_s=5.0, skin=1e-4)
    w, h = spec.wall_pos[1] - spec.wall_pos[0], spec.wall_pos[3] - spec.wall_pos[2]
    squeeze = np.array([w, -w, h, -h]) / h  # m/s, inward, equal strain rates
    checks = contacts = 0
    for block in range(60):
        if block < 10:
            sim.wall_vel[:] = 0.15 * squeeze  # compress to a contact network
        else:
            sim.wall_vel[:] = 0.6 * np.sin(2 * np.pi * (block - 10) / 8) * squeeze  # shake about it
        sim.run(1000)
        active = {(int(sim.contacts.pair_i[k]), int(sim.contacts.pair_j[k])) for k in sim.active_pairs()}
        assert active == set(naive_pairs(sim.pos, sim.radius, 0.0))
        checks += 1
        contacts += len(active)
    assert sim.rebuilds > 100
    assert contacts / checks > 1.2 * spec.n  # a real contact network (coordination > 2.4)


def test_tangential_history_survives_rebuilds():
    """A sheared contact keeps its spring force across Verlet rebuilds that renumber the pair list.

    Run A: two adhering discs (P_s = 5 N, no tangential dashpot), one spinning, alone: the
    tangential spring oscillates about zero with an amplitude of about 1 N, below the slip limit.
    Run B: the same pair (discs 2 and 3) plus a fast spectator disc 0 flying past a resting disc 1 far away: it forces a
    rebuild every few dozen steps and its pair (0, 1) enters the sorted list in front of (2, 3),
    so the pair moves within the table. The pair's history, forces and motion must be bit-identical.
    """
    mat = with_params(etas_pp=0.0)
    kn = mat.pair_law().kn
    p_s = 5.0
    d = R_SMALL + R_LARGE - p_s / kn
    pair_pos = np.array([[0.3, 0.3], [0.3 + d, 0.3]])
    pair_r = np.array([R_SMALL, R_LARGE])
    walls = [-1.0, 1.0, -1.0, 1.0]
    a = Simulation(pair_pos, pair_r, walls, material=mat, p_s=p_s, omega=[0.0, 10.0])
    spectator = np.array([[-0.01, R_SMALL + R_SMALL + 2e-4], [0.0, 0.0]])
    b = Simulation(np.vstack([spectator, pair_pos]), np.r_[R_SMALL, R_SMALL, pair_r], walls, material=mat,
                   p_s=p_s, vel=[[20.0, 0.0], [0, 0], [0, 0], [0, 0]], omega=[0.0, 0.0, 0.0, 10.0])
    moved = False
    loaded = 0.0
    for _ in range(100):
        a.run(50)
        b.run(50)
        kb = int(np.flatnonzero((b.contacts.pair_i == 2) & (b.contacts.pair_j == 3))[0])
        moved |= kb != 0
        np.testing.assert_array_equal(b.pos[2:], a.pos)
        np.testing.assert_array_equal(b.omega[2:], a.omega)
        assert b.contacts.pair_fs[kb] == a.contacts.pair_fs[0]
        loaded = max(loaded, abs(a.contacts.pair_fs[0]))
    assert moved and b.rebuilds > 50 and a.rebuilds < 5
    assert loaded > 0.3  # N: the spring carried load through the rebuilds
    assert np.abs(b.pos[1]).max() == 0.0 and b.pos[0, 0] > 0.005  # the spectator passed without touching
