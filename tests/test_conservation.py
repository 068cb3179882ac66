"""Conservation laws of the leap-frog DEM (seed section 3.1 contact law, central differences).

* energy with every dashpot off and no Coulomb slip: a frictionless gas and a frictional,
  adhering lattice whose contacts never open or slide;
* linear momentum of a free assembly (walls never touched), with Table I damping, friction and
  adhesion;
* action = reaction: the pair forces of any state sum to zero to round-off.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import R_SMALL, undamped

from dem_lab.core import Material, Simulation, critical_time_step
from dem_lab.core.contact_law import pair_forces
from dem_lab.core.neighbours import build_pairs

FAR_WALLS = [-1.0, 1.0, -1.0, 1.0]  # m: a box no disc reaches in these runs


def energy_series(sim, n_samples, every):
    """Total mechanical energy (J) sampled every ``every`` steps at integer times ``t_n``.

    ``E_n = KE(v_n) + sum_contacts (kn delta_n^2 / 2 - P_s delta_n) + sum T_spring^2 / (2 ks)``
    with ``v_n = (v_{n-1/2} + v_{n+1/2}) / 2`` (leap-frog), ``delta_n`` from ``x_n`` and the
    tangential spring stored at step ``n``. ``-P_s delta`` is the potential of the constant
    adhesive force of Eq. 5 (acting while ``delta > 0``). Walls are never touched here.
    Returns an array ``(n_samples, 3)`` of (kinetic, normal, tangential) energy and the largest
    stability index ``rho = |T| / (mu (N + P_s))`` (seed Eq. 6) met at the samples (1 = slip).
    """
    law = sim.material.pair_law()
    kn, ks, mu = law.kn, law.ks, law.mu
    out = []
    rho_max = 0.0
    for _ in range(n_samples):
        sim.run(every - 1)
        x_n, v_old, w_old = sim.pos.copy(), sim.vel.copy(), sim.omega.copy()
        sim.run(1)
        assert sim.wall_contacts.sum() == 0
        v = 0.5 * (v_old + sim.vel)
        w = 0.5 * (w_old + sim.omega)
        ke = 0.5 * np.sum(sim.mass[:, None] * v**2) + 0.5 * np.sum(sim.inertia * w**2)
        c = sim.contacts
        k = int(c.n_pairs[0])
        i, j = c.pair_i[:k], c.pair_j[:k]
        ov = np.clip(sim.radius[i] + sim.radius[j] - np.linalg.norm(x_n[j] - x_n[i], axis=1), 0.0, None)
        pe = np.sum(0.5 * kn * ov**2 - sim.p_s * ov)
        te = np.sum(c.pair_fs[:k] ** 2) / (2.0 * ks) if ks > 0 else 0.0
        out.append((ke, pe, te))
        on = c.pair_fn[:k] > 0.0
        if mu > 0 and on.any():
            rho = np.abs(c.pair_ft[:k][on]) / (mu * (c.pair_fn[:k][on] + sim.p_s))
            rho_max = max(rho_max, float(rho.max()))
    return np.array(out), rho_max


def test_energy_conserved_frictionless_gas(small_specimen):
    """Frictionless, undamped gas of 120 discs: total energy drift bounded.

    Measured (dt = 2e-7 s, 20 000 steps, ~30 Verlet rebuilds, normal elastic energy up to 9 % of
    the total): max |E/E_0 - 1| = 6e-5, drift of the mean 3e-5. Bounds: 1e-3 and 3e-4.
    """
    rng = np.random.default_rng(0)
    mat = undamped(phi_pp_deg=0.0)
    spec = small_specimen
    sim = Simulation(spec.pos, spec.radius, FAR_WALLS, material=mat, vel=rng.normal(0.0, 0.5, (spec.n, 2)))
    e, _ = energy_series(sim, 200, 100)
    total = e.sum(axis=1)
    assert e[:, 1].max() > 0.03 * total[0]  # collisions really stored elastic energy
    assert sim.rebuilds > 10
    assert np.abs(total / total[0] - 1.0).max() < 1e-3
    assert abs(total[-20:].mean() - total[:20].mean()) / total[0] < 3e-4


def test_energy_conserved_frictional_adhering_lattice(make_lattice):
    """Undamped, frictional (Table I ks, phi = 16 deg) lattice held by ``P_s = 5 N``, never slipping.

    36 discs on a triangular lattice at the equilibrium overlap ``P_s / kn``, given random
    velocities and spins: no contact opens (the kinetic energy is far below the binding energy)
    and ``|T| << mu (N + P_s)``, so the incremental tangential spring must store and return
    energy. The excitation energy ``E - E_eq`` (``E_eq = -Z P_s^2 / (2 kn)`` per bond) was
    measured over 40 000 steps: max deviation 4e-4, drift of the mean 1e-5, tangential spring
    energy up to half of it. Bounds: 3e-3 and 3e-4. The wrong sign of the rotational term in
    ``v_t`` (docs/physics.md) makes this energy grow without bound.
    """
    mat = undamped()
    kn = mat.pair_law().kn
    p_s = 5.0
    pos, radius = make_lattice(6, 6, overlap=p_s / kn)
    rng = np.random.default_rng(1)
    sim = Simulation(pos, radius, FAR_WALLS, material=mat, p_s=p_s, vel=rng.normal(0.0, 3e-3, pos.shape),
                     omega=rng.normal(0.0, 3.0, radius.size))
    sim.run(1)
    n_bonds = len(sim.active_pairs())
    e, rho_max = energy_series(sim, 400, 100)
    excitation = e.sum(axis=1) + n_bonds * p_s**2 / (2.0 * kn)
    assert len(sim.active_pairs()) == n_bonds == 85  # no bond opened
    assert 0.01 < rho_max < 0.5  # sticking contacts, well below slip
    assert e[:, 2].max() > 0.2 * excitation[0]  # the tangential spring matters
    assert np.abs(excitation / excitation[0] - 1.0).max() < 3e-3
    assert abs(excitation[-40:].mean() - excitation[:40].mean()) / excitation[0] < 3e-4


def test_momentum_conserved_free_assembly(small_specimen):
    """Total linear momentum of a free assembly is constant to round-off (Table I, friction, P_s = 5 N).

    Contact forces come in equal and opposite pairs, so ``sum m v_{n+1/2} = sum m v_{n-1/2}``
    exactly up to floating-point rounding; walls are far away and never touched.
    """
    rng = np.random.default_rng(4)
    spec = small_specimen
    sim = Simulation(spec.pos, spec.radius, FAR_WALLS, material=Material(), p_s=5.0,
                     vel=rng.normal(0.0, 0.5, (spec.n, 2)), omega=rng.normal(0.0, 100.0, spec.n))
    p0 = (sim.mass[:, None] * sim.vel).sum(axis=0)
    scale = np.sum(sim.mass[:, None] * np.abs(sim.vel))
    ke0 = sim.kinetic_energy()
    contacts_seen = 0
    for _ in range(50):
        sim.run(200)
        assert sim.wall_contacts.sum() == 0
        contacts_seen += len(sim.active_pairs())
        p = (sim.mass[:, None] * sim.vel).sum(axis=0)
        assert np.abs(p - p0).max() < 1e-12 * scale
    assert contacts_seen > 100
    assert sim.kinetic_energy() < 0.9 * ke0  # dashpots and friction did act


def test_action_equals_reaction(make_random_assembly):
    """The particle-particle forces of a dense, overlapping random state sum to zero to round-off."""
    mat = Material()
    for seed in range(3):
        pos, radius, box = make_random_assembly(n=200, seed=seed, phi=0.95)
        rng = np.random.default_rng(seed)
        vel = rng.normal(0.0, 0.1, pos.shape)
        omega = rng.normal(0.0, 50.0, radius.size)
        cap = 50 * radius.size
        pi_, pj_ = np.zeros(cap, np.int64), np.zeros(cap, np.int64)
        k = build_pairs(pos, radius, 0.0, *box[[0, 2, 1, 3]], pi_, pj_)
        fs = rng.normal(0.0, 1.0, k)
        fn, ft = np.zeros(k), np.zeros(k)
        force, torque = np.zeros_like(pos), np.zeros(radius.size)
        pair_forces(pos, vel, omega, radius, pi_, pj_, fs, fn, ft, k, mat.pair_law(5.0), 2e-7,
                    force, torque)
        assert np.count_nonzero(fn) > radius.size  # a real contact network
        total = force.sum(axis=0)
        assert np.abs(total).max() < 1e-13 * np.abs(force).sum()


def test_lattice_at_rest_stays_at_rest(make_lattice):
    """A lattice of adhering discs at the equilibrium overlap ``P_s / kn`` feels no force (Eq. 5)."""
    mat = Material()
    kn = mat.pair_law().kn
    pos, radius = make_lattice(5, 4, r=R_SMALL, overlap=5.0 / kn)
    sim = Simulation(pos, radius, FAR_WALLS, material=mat, p_s=5.0)
    sim.run(100)
    assert np.abs(sim.force).max() < 1e-6 * 5.0
    assert np.abs(sim.pos - pos).max() < 1e-12


# -- stability of a dense jammed assembly (validation run, minutes) -----------------------------------
def _jammed_state(n=800, seed=0, strain=0.05):
    """An ``n``-disc paper specimen compressed by the walls to a volumetric strain ``strain``
    (Table I, P_s = 0, walls at 0.05 m/s, dt = 0.25 critical) and held 10 000 steps with the walls fixed."""
    from dem_lab.specimen import Specimen

    spec = Specimen.generate(n=n, seed=seed)
    mat = Material()
    dt_c = critical_time_step(spec.radius, mat)
    sim = Simulation(spec.pos, spec.radius, spec.wall_pos, material=mat, dt=0.25 * dt_c)
    w0 = spec.wall_pos.copy()
    area0 = (w0[1] - w0[0]) * (w0[3] - w0[2])
    inward = np.array([1.0, -1.0, 1.0, -1.0]) * np.r_[[w0[1] - w0[0]] * 2, [w0[3] - w0[2]] * 2] / (w0[3] - w0[2])
    sim.run(5000)  # let the generation overlaps relax
    while 1.0 - (sim.wall_pos[1] - sim.wall_pos[0]) * (sim.wall_pos[3] - sim.wall_pos[2]) / area0 < strain:
        sim.wall_vel[:] = 0.05 * inward
        sim.run(500)
    sim.wall_vel[:] = 0.0
    sim.run(10000)
    return sim, dt_c


def _grows(state, dt, steps=20000, seed=0, local_damping=0.0):
    """Run a copy of ``state`` at ``dt`` (s) with a 1 mm/s random kick; True if the kinetic energy grew > 10x.

    ``dt`` may exceed the refusal limit: the copy's step is then set behind the setter's back, a
    measurement harness only.
    """
    from dem_lab.core import SimulationError
    from dem_lab.core.state import ContactTable

    rng = np.random.default_rng(seed)
    sim = Simulation(state.pos, state.radius, state.wall_pos, material=state.material,
                     dt=min(dt, state.dt_critical), local_damping=local_damping,
                     contacts=ContactTable.from_arrays(state.n, state.contacts.arrays()),
                     vel=state.vel + rng.normal(0.0, 1e-3, state.vel.shape), omega=state.omega)
    sim._dt = dt
    ke0 = sim.kinetic_energy()
    try:
        sim.run(steps)
    except SimulationError:
        return True
    return sim.kinetic_energy() > 10.0 * ke0


@pytest.mark.validate
def test_dense_jammed_assembly_stable_dt_fraction():
    """Largest stable ``dt`` of a dense jammed 800-disc assembly, as a fraction of ``critical_time_step``.

    Measured (800 discs, seed 0, Table I, P_s = 0, bisection on a 10x kinetic-energy growth over
    20 000 steps): at 5 % volumetric strain (65 MPa, coordination 3.7) the threshold is 0.372-0.375;
    at 3.5 % (16 MPa, 3.3) 0.39; at 3 % (2.9 MPa, 2.9, just past jamming) about 0.98. The
    single-contact limit that ``Simulation`` refuses above is therefore not safe for dense
    assemblies; the paper's dt = 2e-7 s (0.309) is stable with a ~20 % margin. Cundall local
    damping lowers the threshold (same state and probe): alpha = 0.1: 0.34, 0.2: 0.31,
    0.3: 0.288, 0.5: 0.25 - so dt = 0.3 critical with alpha = 0.3 is unstable in a dense pack.
    """
    state, dt_c = _jammed_state()
    assert 2 * len(state.active_pairs()) / state.n > 3.3
    lo, hi = 0.2, 1.0
    assert not _grows(state, lo * dt_c) and _grows(state, hi * dt_c)
    for _ in range(6):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _grows(state, mid * dt_c) else (mid, hi)
    print(f"dense jammed assembly: stable dt fraction in [{lo:.3f}, {hi:.3f}] of critical_time_step")
    assert lo > 2e-7 / dt_c  # the paper's time increment is stable
    assert not _grows(state, 0.25 * dt_c, local_damping=0.3)
