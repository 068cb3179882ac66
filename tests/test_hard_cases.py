"""Hard cases for numerical stability: adhesion far above the contact forces, instantaneous
release of ``P_s``, very high stress, 1:10 size ratio, platen impacts, the time-step limit, long
holds, escaped discs and non-finite states.

Each test's docstring names the protection it guards; the test fails if that protection is
removed. The default run uses 300-disc specimens at the fixed settings ``fast()`` (real disc
masses, so that nothing here depends on how the presets are tuned; about 30 s on 2 cores); the
``validate`` tests repeat the cases on 800-disc specimens at ``Fidelity.paper()``.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import xarray as xr

from dem_lab import Fidelity, Specimen, StageError, TriaxialCell
from dem_lab.core import Material, Simulation, SimulationError, critical_time_step
from dem_lab.core.integrator import single_contact_dt_limit
from dem_lab.core.state import ContactTable, disc_mass
from dem_lab.core.walls import WALL_AXIS, WALL_SIDE

OVERLAP_BOUND = 0.01  # largest particle overlap / smaller radius accepted at 2000 kPa


def fast(**changes) -> Fidelity:
    """Fast settings of the default hard cases (the quick preset of 2026-12-14 before mass scaling):
    dt 0.3 of critical, inertial number 2e-3, 1 % stress and 0.01 unbalanced-force tolerance."""
    base = dict(dt_fraction=0.3, local_damping=0.0, mass_scale=1.0, inertial_number=2e-3, stress_tol=0.01,
                unbalanced_tol=0.01, record_interval=2000, wet_increments=5)
    return Fidelity(**{**base, **changes})


@pytest.fixture(scope="module")
def specimen():
    # 300 discs: smaller specimens of the paper's grading are jammed by the walls and do not collapse
    return Specimen.generate(n=300, seed=3)


def make_cell(spec, fidelity=None, **kw):
    return TriaxialCell(spec, fidelity=fidelity or fast(), progress=False, **kw)


STATE_VARS = ("sigma1", "sigma3", "sigma1_contact", "sigma3_contact", "eps1", "eps3", "e", "kinetic_energy",
              "max_overlap", "coordination", "fabric_anisotropy")


def assert_all_finite(ds: xr.Dataset) -> None:
    """The recorded state is finite (``unbalanced_force`` is +inf by definition without contacts)."""
    for name in STATE_VARS:
        assert np.all(np.isfinite(ds[name].values)), name
    assert not np.any(np.isnan(ds.unbalanced_force.values))


def assert_inside(sim) -> None:
    """Every disc centre lies inside the four walls."""
    for w in range(4):
        assert np.all(WALL_SIDE[w] * (sim.pos[:, WALL_AXIS[w]] - sim.wall_pos[w]) >= 0.0), w


def unbalanced_ratio(sim) -> float:
    """Yade's unbalanced force: mean |net force| over discs / mean normal force of touching pairs."""
    c = sim.contacts
    fn = c.pair_fn[: int(c.n_pairs[0])]
    return float(np.linalg.norm(sim.force, axis=1).mean() / fn[fn > 0].mean())


def elastic_wall_stresses(sim) -> tuple[float, float]:
    """``(sigma1, sigma3)`` (kPa) from the platen/wall springs alone, ``k'_N sum delta / L`` (the
    servo's reading; it equals the wall stress at rest)."""
    overlap = np.maximum(sim.radius[:, None] - WALL_SIDE * (sim.pos[:, WALL_AXIS] - sim.wall_pos), 0.0)
    load = sim.material.kn_pw * overlap.sum(axis=0)  # N per m of thickness
    w = sim.wall_pos
    return (0.5 * (load[2] + load[3]) / (w[1] - w[0]) / 1e3, 0.5 * (load[0] + load[1]) / (w[3] - w[2]) / 1e3)


def elastic_energy(sim) -> float:
    """Energy (J) stored in the normal springs of the particle contacts, sum N^2 / (2 k_N)."""
    c = sim.contacts
    fn = c.pair_fn[: int(c.n_pairs[0])]
    return float(np.sum(fn**2) / (2.0 * sim.material.pair_law().kn))


def max_overlap_naive(sim) -> float:
    """Largest particle-particle overlap / smaller radius, by an O(N^2) search over all pairs."""
    d = np.linalg.norm(sim.pos[:, None, :] - sim.pos[None, :, :], axis=2)
    rsum = sim.radius[:, None] + sim.radius[None, :]
    rmin = np.minimum(sim.radius[:, None], sim.radius[None, :])
    ratio = (rsum - d) / rmin
    np.fill_diagonal(ratio, -np.inf)
    return float(max(ratio.max(), 0.0))


def kicked_copy(sim, dt, kick=1e-3, seed=0) -> Simulation:
    """A copy of ``sim`` with random velocities of ``kick`` m/s added; ``dt`` (s) may exceed the
    refusal limit (set behind the setter's back: a measurement harness only)."""
    rng = np.random.default_rng(seed)
    copy = Simulation(sim.pos, sim.radius, sim.wall_pos, material=sim.material, dt=sim.dt, p_s=sim.p_s,
                      local_damping=sim.local_damping, contacts=ContactTable.from_arrays(sim.n, sim.contacts.arrays()),
                      vel=sim.vel + rng.normal(0.0, kick, sim.vel.shape), omega=sim.omega)
    copy._dt = dt
    return copy


def held_after_a_kick(cell, p_kpa, chunks, steps):
    """``set_adhesion(5 N)``, ``compress(p_kpa)``, then a kicked copy held for ``chunks`` x ``steps``
    steps; returns the copy, its starting kinetic energy (J) and the energy after each chunk."""
    cell.set_adhesion(5.0)
    cell.compress(p_kpa)
    sim = kicked_copy(cell.sim, cell.sim.dt)
    ke0 = sim.kinetic_energy()
    history = []
    for _ in range(chunks):
        sim.run(steps)
        history.append(sim.kinetic_energy())
    return sim, ke0, history


# ------------------------------------------------------------------ adhesion and its release
def _adhesion_at_low_stress(spec, fidelity):
    f = fidelity
    cell = make_cell(spec, f)
    cell.set_adhesion(20.0)
    cell.compress(1.0)
    assert_all_finite(cell.results)
    assert all(abs(s - 1.0) <= f.stress_tol for s in elastic_wall_stresses(cell.sim))
    assert unbalanced_ratio(cell.sim) <= f.unbalanced_tol
    assert cell.sim.kinetic_energy() < 1e-3 * elastic_energy(cell.sim)
    assert float(cell.results.max_overlap.max()) < 1e-3
    assert_inside(cell.sim)


def test_adhesion_far_above_contact_forces_reaches_equilibrium(specimen):
    """P_s = 20 N at 1 kPa: the walls carry ~0.06 N per disc against 20 N of adhesion at every
    contact, so the wall stress alone says little about rest.

    Guards the cell's equilibrium test (``_at_equilibrium``: stress tolerance and unbalanced-force
    ratio), run here at a tight ``unbalanced_tol = 3e-5``. Checked independently of the cell:
    the spring stress on the walls within tolerance, the net forces on the discs (unbalanced
    ratio <= 3e-5), the kinetic energy (< 1e-3 of the energy in the contact springs), finite
    records, overlaps < 0.1 % of a radius, every disc inside. Measured with the unbalanced
    criterion removed: the stage ends at an unbalanced ratio of 1.0e-4 (3.5e-4 with only the
    stress criterion left)."""
    _adhesion_at_low_stress(specimen, fast(unbalanced_tol=3e-5))


def _release(spec, fidelity, p):
    cell = make_cell(spec, fidelity)
    cell.set_adhesion(20.0)
    cell.compress(p)
    e0 = cell.measure.void_ratio()
    cell.wet(increments=1)
    e1 = cell.measure.void_ratio()
    assert_all_finite(cell.results)
    assert_inside(cell.sim)
    assert unbalanced_ratio(cell.sim) <= fidelity.unbalanced_tol
    cell.compress(p)  # hold the same stress again: the collapse must already be over
    e2 = cell.measure.void_ratio()
    return e0 - e1, abs(e2 - e1)


def test_instantaneous_release_collapses_and_stays_finite(specimen):
    """``wet(increments=1)``: P_s drops from 20 N to 0 in one step at 50 kPa; the bonded open
    structure (e = 0.262) falls in.

    Guards the end of the wetting stage at equilibrium after the collapse (stress tolerance and
    unbalanced-force ratio, here ``unbalanced_tol = 1e-4``): checked independently by the net
    forces on the discs and by holding the same stress again afterwards (e moves by < 2 % of the
    collapse). Measured: de = 0.031, the re-hold moves e by ~1e-6; with the unbalanced criterion
    removed the stage ends at an unbalanced ratio of 4e-3 (0.066 with only the stress criterion
    left: discs still falling), and with no equilibrium test at all it ends mid-collapse."""
    de, drift = _release(specimen, fast(unbalanced_tol=1e-4), 50.0)
    assert de > 0.01
    assert drift < 0.02 * de


# ------------------------------------------------------------------------- extreme geometry
def test_overlap_at_2000_kPa_is_recorded_and_bounded(specimen):
    """2000 kPa, the top of the seed's stress range (Fig. 6): the largest particle overlap / smaller
    radius, recorded as ``max_overlap``, stays below OVERLAP_BOUND = 1 % (measured 0.26 %).

    Guards the ``max_overlap`` record: it must equal an independent O(N^2) search over all pairs
    (a Verlet list that missed pairs, or a record that stopped being computed, fails), and the
    bound says the linear contacts stay in their small-overlap range at 2000 kPa."""
    cell = make_cell(specimen)
    cell.compress(2000.0)
    rec = cell.results
    assert float(rec.max_overlap[-1]) == pytest.approx(max_overlap_naive(cell.sim), rel=1e-9)
    assert 0.0 < float(rec.max_overlap.max()) < OVERLAP_BOUND
    wall_overlap = cell.sim.radius[:, None] - WALL_SIDE * (cell.sim.pos[:, WALL_AXIS] - cell.sim.wall_pos)
    assert float(np.max(wall_overlap / cell.sim.radius[:, None])) < OVERLAP_BOUND
    assert_inside(cell.sim)


@pytest.fixture(scope="module")
def size_ratio_10():
    """48 discs of 10 mm and 252 of 1 mm diameter (1:10; 5 % of the solid area small), e0 = 0.28."""
    return Specimen.generate(n=300, seed=1, d_small=1e-3, d_large=1e-2, area_fraction_small=0.05, e0=0.28)


def test_size_ratio_1_to_10(size_ratio_10):
    """Discs of 1 mm and 10 mm: the small ones are 100x lighter, so their contacts set the step.

    Guards ``critical_time_step`` taking the lightest disc: the cell's dt must lie below the
    single-contact limit of two 1 mm discs computed here from Table I, and compression to 100
    kPa, an instantaneous wetting and 500 kPa stay finite with every small disc inside the cell
    and no overlap above 1 % of the smaller radius. A limit taken from the large discs would
    be ~25x too long and the small discs would blow up."""
    spec = size_ratio_10
    material = Material()
    m, _ = disc_mass(np.array([5e-4]), material.density, material.thickness)
    kn, etan = material.pair_law().kn, material.pair_law().etan
    assert critical_time_step(spec.radius, material) <= single_contact_dt_limit(kn, etan, m[0] / 2)
    cell = make_cell(spec, fast(dt_fraction=0.33))
    assert cell.sim.dt <= 0.33 * single_contact_dt_limit(kn, etan, m[0] / 2)
    cell.set_adhesion(5.0)
    cell.compress(100.0)
    cell.wet(increments=1)
    cell.compress(500.0)
    assert_all_finite(cell.results)
    assert_inside(cell.sim)
    assert float(cell.results.max_overlap.max()) < 0.01


@pytest.mark.parametrize("speed", [0.1, 1.0, 10.0])
def test_disc_hits_platen_at_table1_stiffness(speed):
    """A 5 mm disc flies into a platen at ``speed`` m/s (a collapse moves discs at < 0.1 m/s) at
    the cell's largest step (0.33 x critical), Table I particle-platen values.

    Guards the particle-platen contact law (``k'_N``, ``eta'_N``, the wall as a body of infinite
    mass) at that step: the disc rebounds slower than it came (restitution < 1), penetrates
    < 1 % of its radius (measured 0.13 % at 10 m/s) and never passes the wall."""
    r, x_wall = 2.5e-3, 0.1
    material = Material()
    dt = 0.33 * critical_time_step(np.array([r]), material)
    sim = Simulation([[x_wall - r - 1e-6, 0.0]], [r], [-0.1, x_wall, -0.1, 0.1], material=material, dt=dt,
                     vel=[[speed, 0.0]])
    worst = 0.0
    for _ in range(600):
        sim.run(1)
        worst = max(worst, r - (x_wall - sim.pos[0, 0]))
    assert sim.vel[0, 0] < 0.0 and abs(sim.vel[0, 0]) < speed
    assert 0.0 < worst < 0.01 * r
    assert_inside(sim)


# ------------------------------------------------------------------------------ time step
@pytest.fixture(scope="module")
def dense_state(specimen):
    """The specimen compressed to 65 MPa (coordination 3.6, overlaps up to 5 %) at 0.33 x critical."""
    cell = make_cell(specimen, fast(dt_fraction=0.33))
    cell.compress(65000.0)
    return cell.sim


def test_dt_just_below_the_limit_is_stable_and_just_above_is_refused(specimen, dense_state):
    """The cell's limit ``network_dt_fraction(alpha) x critical_time_step`` (0.33 without local
    damping) and the Simulation's single-contact limit.

    Guards both refusals: just above either limit, ``ValueError`` names the dt and the limit; just
    below, a densest-case assembly (65 MPa) kicked with 1 mm/s loses > 90 % of its kinetic
    energy in 20 000 steps. The same kick at 0.5 x critical (accepted by the Simulation, refused
    by the cell) makes the energy grow: the cell's stricter limit is needed."""
    from dem_lab.cell.triaxial import network_dt_fraction

    sim = dense_state
    limit = network_dt_fraction(0.0) * sim.dt_critical
    with pytest.raises(ValueError, match=rf"dt = {1.01 * limit:.4g} s .*need dt <= {limit:.4g} s"):
        make_cell(specimen, fast(dt=1.01 * limit))
    make_cell(specimen, fast(dt=0.999 * limit))
    with pytest.raises(ValueError, match=rf"dt = {1.001 * sim.dt_critical!r} s.*need 0 < dt <= "
                                         rf"{sim.dt_critical:.4g} s"):
        Simulation(sim.pos, sim.radius, sim.wall_pos, dt=1.001 * sim.dt_critical)
    below = kicked_copy(sim, 0.999 * limit)
    ke0 = below.kinetic_energy()
    below.run(20000)
    assert below.kinetic_energy() < 0.1 * ke0
    above = kicked_copy(sim, 0.5 * sim.dt_critical)
    above.run(20000)
    assert above.kinetic_energy() > 2.0 * ke0


def test_long_hold_has_no_energy_blow_up(specimen):
    """300 000 steps (58 ms) with the walls fixed at 100 kPa, starting from a 1 mm/s kick.

    Guards the energy balance of the contact law over long runs: the sign of the rotational term
    in the relative tangential velocity (docs/physics.md) and the Verlet rebuilds before a
    disc moves half the skin. The kinetic energy never exceeds its starting value, ends below
    1e-3 of it, and every disc stays inside. Measured with the opposite rotational sign: contacts
    feed energy in and the compression before the hold never settles (unbalanced ratio 0.52 after
    3 000 000 steps); without rebuilds the walls never load the specimen."""
    sim, ke0, history = held_after_a_kick(make_cell(specimen), 100.0, chunks=30, steps=10000)
    assert max(history) <= ke0
    assert history[-1] < 1e-3 * ke0
    assert_inside(sim)


# ------------------------------------------------------------------------ failure detection
def test_escaped_disc_raises_naming_particle_and_step():
    """A disc at 1e5 m/s crosses the right wall (x = 0.095 m) between steps 4 and 5 (2 cm per step).

    Guards the kernel's escape check (``STATUS_ESCAPED``) and the Simulation's message: a
    ``SimulationError`` with ``particle = 2`` and ``step = 5``, both named in the message."""
    pos = [[-0.05, 0.0], [-0.05, 0.02], [0.0, 0.0]]
    sim = Simulation(pos, [2.5e-3] * 3, [-0.1, 0.095, -0.1, 0.1], dt=2e-7,
                     vel=[[0.0, 0.0], [0.0, 0.0], [1e5, 0.0]])
    with pytest.raises(SimulationError, match=r"disc 2 left the cell at step 5") as info:
        sim.run(100)
    assert info.value.particle == 2 and info.value.step == 5
    assert sim.step_count == 5


@pytest.mark.parametrize("threads", [None, 1])
@pytest.mark.parametrize("field, index", [("pos", (1, 0)), ("pos", (1, 1)), ("vel", (1, 0)), ("vel", (1, 1)),
                                          ("omega", (1,))])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_each_nonfinite_degree_of_freedom_is_caught_at_the_next_step(field, index, bad, threads):
    """A NaN or infinity in any of a disc's five state values (x, y, v_x, v_y, omega) stops the
    run at the next step naming that disc.

    Guards the kernel's finiteness test against a compiler that folds it away: with the
    ``reassoc`` and ``nsz`` fast-math flags (left out of ``core.jit`` for this reason) a NaN or
    infinite position went undetected."""
    sim = Simulation([[0.0, 0.0], [0.02, 0.0], [0.04, 0.0]], [2.5e-3] * 3, [-0.1, 0.1, -0.1, 0.1],
                     threads=threads)
    sim.run(3)
    getattr(sim, field)[index] = bad
    with pytest.raises(SimulationError, match=r"non-finite state of disc 1 at step 4") as info:
        sim.run(10)
    assert info.value.particle == 1 and info.value.step == 4


def test_escape_in_a_cell_raises_stage_error(specimen, tmp_path):
    """The topmost disc is given 1e5 m/s upwards during a stage and jumps over the top platen.

    Guards the cell's handling of a ``SimulationError``: a ``StageError`` naming the stage, the step
    and the disc, the records kept in ``cell.results`` and written to the autosave file."""
    cell = make_cell(specimen, autosave=tmp_path / "auto.nc")
    cell.compress(10.0)
    n_rec = cell.results.sizes["record"]
    k = int(np.argmax(cell.sim.pos[:, 1]))
    cell.sim.vel[k] = [0.0, 1e5]
    with pytest.raises(StageError, match=rf"stage 1 \(compress.*disc {k}: disc {k} left the cell") as info:
        cell.compress(20.0)
    assert f"step {cell.sim.step_count}" in str(info.value)
    assert cell.results.sizes["record"] >= n_rec
    with xr.open_dataset(tmp_path / "auto.nc", engine="netcdf4") as ds:
        assert ds.sizes["record"] >= n_rec


def test_nonfinite_state_raises_within_one_record_and_keeps_results(specimen, tmp_path):
    """A NaN appears in one disc's velocity during a stage.

    Guards the kernel's finiteness check (``STATUS_NONFINITE``) and its path to the user: the
    next step raises a ``StageError`` naming the stage (index and kind), the step and a disc
    (the poisoned disc or one it touches, which sees its forces first); the error comes within
    one record interval of the fault; the records before it are finite and kept in
    ``cell.results`` and in the autosave file. Without the check the NaN spreads through the
    contacts without an error naming it."""
    f = fast(record_interval=200)
    cell = make_cell(specimen, f, autosave=tmp_path / "auto.nc")
    cell.set_adhesion(5.0)
    cell.compress(10.0)
    before = cell.results
    k = specimen.n - 1
    c = cell.sim.contacts
    act = cell.sim.active_pairs()
    neighbours = set(c.pair_j[act][c.pair_i[act] == k]) | set(c.pair_i[act][c.pair_j[act] == k]) | {k}
    step0 = cell.sim.step_count
    cell.sim.vel[k, 0] = math.nan
    with pytest.raises(StageError, match=r"stage 2 \(compress: compress to p = 20 kPa\) failed at step "
                                         r"(\d+), disc (\d+): non-finite state") as info:
        cell.compress(20.0)
    step, disc = (int(v) for v in re.search(r"at step (\d+), disc (\d+)", str(info.value)).groups())
    assert step - step0 <= f.record_interval
    assert disc in neighbours
    kept = cell.results
    assert kept.sizes["record"] >= before.sizes["record"]
    xr.testing.assert_identical(kept.isel(record=slice(0, before.sizes["record"]))[["e", "sigma1", "step"]],
                                before[["e", "sigma1", "step"]])
    assert_all_finite(before)
    with xr.open_dataset(tmp_path / "auto.nc", engine="netcdf4") as ds:
        assert ds.sizes["record"] == kept.sizes["record"]
        np.testing.assert_array_equal(ds.e.values, kept.e.values)


# ---------------------------------------------------------------- validation (paper scale)
@pytest.fixture(scope="module")
def paper_800():
    return Specimen.generate(n=800, seed=0)


@pytest.mark.validate
def test_validate_adhesion_far_above_contact_forces_800(paper_800):
    """As the default test, on 800 discs at ``Fidelity.paper(unbalanced_tol=3e-5)`` (same protection)."""
    _adhesion_at_low_stress(paper_800, Fidelity.paper(unbalanced_tol=3e-5))


@pytest.mark.validate
def test_validate_instantaneous_release_800(paper_800):
    """As the default test, on 800 discs at ``Fidelity.paper(unbalanced_tol=1e-4)`` at 100 kPa (same
    protection)."""
    de, drift = _release(paper_800, Fidelity.paper(unbalanced_tol=1e-4), 100.0)
    assert de > 0.01
    assert drift < 0.02 * de


@pytest.mark.validate
def test_validate_overlap_at_2000_kPa_800(paper_800):
    """800 discs at ``Fidelity.paper()`` with P_s = 20 N compressed to 2000 kPa: ``max_overlap``
    equals the O(N^2) search and stays below OVERLAP_BOUND (same protection as the default test)."""
    cell = make_cell(paper_800, Fidelity.paper())
    cell.set_adhesion(20.0)
    cell.compress(2000.0)
    assert float(cell.results.max_overlap[-1]) == pytest.approx(max_overlap_naive(cell.sim), rel=1e-9)
    assert float(cell.results.max_overlap.max()) < OVERLAP_BOUND
    assert_inside(cell.sim)


@pytest.mark.validate
def test_validate_long_hold_800(paper_800):
    """2 000 000 steps (0.4 s) at 196 kPa with P_s = 5 N from a 1 mm/s kick on 800 discs at the
    paper's dt: the kinetic energy stays below its start and ends below 1e-3 of it (same
    protection as the default test)."""
    sim, ke0, history = held_after_a_kick(make_cell(paper_800, Fidelity.paper()), 196.0, chunks=40, steps=50000)
    assert max(history) <= ke0 and history[-1] < 1e-3 * ke0
    assert_inside(sim)
