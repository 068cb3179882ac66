"""The contact law (seed section 3.1, Eq. 5, 7-8) against analytic solutions and the naive reference.

* head-on collisions of two discs and of a disc with a wall against the closed-form solution of
  the linear spring-dashpot with the no-tension clip (Schwager & Poeschel 2007), for an
  underdamped material and for Table I itself (overdamped);
* tangential loading: elastic ``T = ks s`` up to the Coulomb limit ``mu N``, then slip at exactly
  ``mu N``; with adhesion the limit is ``mu (N + P_s)`` (Eq. 7-8); torques ``r T``;
* ``pair_forces`` / the wall contacts (``walls.wall_contact``, through ``naive.reference_wall_forces``)
  equal :mod:`naive` on two and three discs along random paths.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import R_LARGE, R_SMALL, with_params
from naive import (
    collision_reference,
    integrate_collision,
    leapfrog_with_external_force,
    naive_pair_forces,
    naive_wall_contact,
    reference_wall_forces,
)

from dem_lab.core import Material, Simulation, critical_time_step
from dem_lab.core.contact_law import pair_forces
from dem_lab.core.state import disc_mass
from dem_lab.core.walls import WALL_AXIS, WALL_NAMES, WALL_SIDE

#: Table I with the particle-particle and particle-platen normal dashpots reduced 20x:
#: damping ratio zeta = 0.13 (pp, small discs) - an underdamped material.
UNDERDAMPED = with_params(etan_pp=7.9e4 / 20, etan_pw=1.1e5 / 20)


def _m_eff(r_i, r_j, material):
    m, _ = disc_mass(np.array([r_i, r_j]), material.density, material.thickness)
    return m[0] * m[1] / (m[0] + m[1])


def _collide_pair(sim, max_steps=200_000):
    """Step until the pair's normal force returns to 0; return (duration (s), rebound rel. velocity (m/s))."""
    c = sim.contacts
    v_in = sim.vel[0, 0] - sim.vel[1, 0]
    start = None
    for k in range(max_steps):
        sim.run(1)
        fn = c.pair_fn[0] if c.n_pairs[0] else 0.0
        if start is None and fn > 0.0:
            start = k
        elif start is not None and fn == 0.0:
            break
    else:
        raise AssertionError("contact never ended")
    sim.run(20)  # free flight: the contact has ended, the velocities no longer change
    assert sim.contacts.pair_fn[0] == 0.0
    return (k - start) * sim.dt, (sim.vel[1, 0] - sim.vel[0, 0]) / v_in


@pytest.mark.parametrize("r_j", [R_SMALL, R_LARGE], ids=["small-small", "small-large"])
@pytest.mark.parametrize("material", [UNDERDAMPED, Material()], ids=["underdamped", "tableI-overdamped"])
def test_two_disc_collision_matches_spring_dashpot_solution(make_two_discs, material, r_j):
    """Restitution and contact duration of a head-on collision equal the analytic solution.

    Reference: Schwager & Poeschel 2007 closed form (:func:`naive.collision_reference`), checked
    here against an RK4 integration of the same ODE. ``m_eff = m_i m_j / (m_i + m_j)``,
    ``k = kn t``, ``eta = etan t`` (Table I values times thickness). With ``dt = t_c / 1000`` the
    leap-frog (dashpot at ``v_{n-1/2}``) measured 0.02 % (underdamped) and 0.3 % (overdamped, e ~ 0.03)
    restitution error and a duration within 3 steps; tolerances are 0.1 % / 1 % and 5 steps.
    """
    kn, etan = material.pair_law().kn, material.pair_law().etan
    m_eff = _m_eff(R_SMALL, r_j, material)
    v0 = 0.5
    t_c, e, _ = collision_reference(kn, etan, m_eff, v0)
    t_rk, e_rk = integrate_collision(kn, etan, m_eff, v0, t_c / 20000)
    assert t_rk == pytest.approx(t_c, rel=1e-9) and e_rk == pytest.approx(e, rel=1e-9)
    overdamped = etan / (2.0 * math.sqrt(kn * m_eff)) > 1.0
    assert overdamped == (material == Material())

    dt = t_c / 1000
    sim = make_two_discs(r_i=R_SMALL, r_j=r_j, gap=0.3 * v0 * dt, v_rel=v0, material=material, dt=dt)
    duration, e_sim = _collide_pair(sim)
    assert e_sim == pytest.approx(e, rel=1e-2 if overdamped else 1e-3)
    assert abs(duration - t_c) <= 5 * dt


@pytest.mark.parametrize("material", [UNDERDAMPED, Material()], ids=["underdamped", "tableI-overdamped"])
@pytest.mark.parametrize("wall", ["right", "top"])
def test_disc_wall_collision_matches_spring_dashpot_solution(material, wall):
    """A disc hitting a rigid platen: ``m_eff = m`` with the particle-platen ``kn'``, ``etan'`` (Table I)."""
    kn_w, etan_w = material.wall_law().kn, material.wall_law().etan
    m, _ = disc_mass(np.array([R_SMALL]), material.density, material.thickness)
    v0 = 0.5
    t_c, e, _ = collision_reference(kn_w, etan_w, float(m[0]), v0)
    dt = t_c / 1000
    axis = 0 if wall == "right" else 1
    pos = np.zeros((1, 2))
    pos[0, axis] = 0.01 - R_SMALL - 0.3 * v0 * dt
    vel = np.zeros((1, 2))
    vel[0, axis] = v0
    sim = Simulation(pos, [R_SMALL], [-0.01, 0.01, -0.01, 0.01], material=material, dt=dt, vel=vel)
    w = WALL_NAMES.index(wall)
    start = None
    for k in range(200_000):
        sim.run(1)
        fn = sim.contacts.wall_fn[0, w]
        if start is None and fn > 0.0:
            start = k
        elif start is not None and fn == 0.0:
            break
    sim.run(20)
    assert sim.contacts.wall_fn[0, w] == 0.0
    assert -sim.vel[0, axis] / v0 == pytest.approx(e, rel=1e-2)
    assert abs((k - start) * dt - t_c) <= 5 * dt


# -- tangential loading ------------------------------------------------------------------------------
def _spin_shear(material, p_s, overlap, n_steps, dt=2e-7):
    """Disc i (radius R_SMALL) spinning at constant omega against a fixed disc j (R_LARGE).

    The centres do not move, so ``N = kn overlap`` stays constant while the contact point slides
    at the constant relative tangential velocity ``v_t = -omega_i r_i`` (contact_law sign
    convention). Returns per-step arrays (T, torque_i, torque_j, force_i) and (N, v_t, s(t)).
    """
    law = material.pair_law(p_s)
    pos = np.array([[0.0, 0.0], [R_SMALL + R_LARGE - overlap, 0.0]])
    radius = np.array([R_SMALL, R_LARGE])
    vel = np.zeros((2, 2))
    omega = np.array([-20.0, 0.0])  # rad/s: v_t = 0.05 m/s
    pi_, pj_ = np.array([0]), np.array([1])
    fs, fn, ft = np.zeros(1), np.zeros(1), np.zeros(1)
    out_t, out_ti, out_tj, out_fi = [], [], [], []
    for _ in range(n_steps):
        force = np.zeros((2, 2))
        torque = np.zeros(2)
        pair_forces(pos, vel, omega, radius, pi_, pj_, fs, fn, ft, 1, law, dt, force, torque)
        out_t.append(ft[0])
        out_ti.append(torque[0])
        out_tj.append(torque[1])
        out_fi.append(force[0].copy())
    v_t = -omega[0] * R_SMALL
    s = v_t * dt * np.arange(1, n_steps + 1)
    return np.array(out_t), np.array(out_ti), np.array(out_tj), np.array(out_fi), law.kn * overlap, v_t, s


@pytest.mark.parametrize("p_s", [0.0, 5.0], ids=["dry", "P_s=5N"])
@pytest.mark.parametrize("etas_pp", [0.0, 1.4e4], ids=["no-dashpot", "tableI-dashpot"])
def test_tangential_elastic_then_coulomb_slip(p_s, etas_pp):
    """``T = ks s + etas v_t`` while ``|T| <= mu (N + P_s)``, then exactly ``mu (N + P_s)`` (Eq. 7-8).

    Torque on each disc is ``r T`` (same sign: the contact force acts at both surfaces), the
    tangential force on i is ``+T t`` and ``P_s`` pulls i towards j along ``n`` (Eq. 5).
    """
    material = with_params(etas_pp=etas_pp)
    law = material.pair_law()
    ks, etas, mu = law.ks, law.etas, law.mu
    overlap = 1e-6  # m
    T, ti, tj, fi, N, v_t, s = _spin_shear(material, p_s, overlap, 3000)
    limit = mu * (N + p_s)
    elastic = ks * s + etas * v_t
    stick = elastic <= limit
    assert stick[:10].all() and not stick[-10:].all()  # the run covers both regimes
    np.testing.assert_allclose(T[stick], elastic[stick], rtol=1e-9)
    np.testing.assert_allclose(T[~stick], limit, rtol=1e-12)
    np.testing.assert_allclose(ti, R_SMALL * T, rtol=1e-12)
    np.testing.assert_allclose(tj, R_LARGE * T, rtol=1e-12)
    # n = +x, t = +y: F_i = -(N - P_s) n + T t
    np.testing.assert_allclose(fi[:, 0], -(N - p_s), rtol=1e-9)
    np.testing.assert_allclose(fi[:, 1], T, rtol=1e-12)


def test_adhesion_raises_slip_limit_by_mu_ps():
    """The slip force with ``P_s`` exceeds the dry one by exactly the nominal cohesion ``mu P_s`` (Eq. 8)."""
    material = with_params(etas_pp=0.0)
    mu = material.mu_pp
    T_dry = _spin_shear(material, 0.0, 1e-6, 3000)[0][-1]
    T_wet = _spin_shear(material, 20.0, 1e-6, 3000)[0][-1]
    assert T_wet - T_dry == pytest.approx(mu * 20.0, rel=1e-9)


# -- kernels equal the naive reference along random paths ---------------------------------------------
def _random_path_check(n_discs, seed, p_s, capillary_range=0.0):
    """Drive ``n_discs`` overlapping discs along random kinematic paths; compare kernel and naive each step.

    Returns the counts of touching, slipping and bridged (gap in ``[0, capillary_range)``) pair-steps."""
    rng = np.random.default_rng(seed)
    law = Material(capillary_range=capillary_range).pair_law(p_s)
    kn, ks, etan, etas, mu = law.kn, law.ks, law.etan, law.etas, law.mu
    radius = rng.uniform(2.5e-3, 4.5e-3, n_discs)
    # every pair starts 2 um into overlap: disc 0 at the origin, disc 1 on +x, disc 2 above
    d = {(i, j): radius[i] + radius[j] - 2e-6 for i in range(n_discs) for j in range(i + 1, n_discs)}
    pos = np.zeros((n_discs, 2))
    pos[1, 0] = d[0, 1]
    if n_discs == 3:
        x2 = (d[0, 2] ** 2 - d[1, 2] ** 2 + d[0, 1] ** 2) / (2 * d[0, 1])
        pos[2] = x2, math.sqrt(d[0, 2] ** 2 - x2**2)
    pos0 = pos.copy()
    pairs = [(i, j) for i in range(n_discs) for j in range(i + 1, n_discs)]
    pi_ = np.array([p[0] for p in pairs], dtype=np.int64)
    pj_ = np.array([p[1] for p in pairs], dtype=np.int64)
    fs = np.zeros(len(pairs))
    fs_ref = fs.copy()
    fn, ft = np.zeros(len(pairs)), np.zeros(len(pairs))
    dt = 2e-7
    touched = slipped = bridged = 0
    for _ in range(400):
        vel = rng.normal(0.0, 0.05, (n_discs, 2))
        omega = rng.normal(0.0, 200.0, n_discs)
        force, torque = np.zeros((n_discs, 2)), np.zeros(n_discs)
        pair_forces(pos, vel, omega, radius, pi_, pj_, fs, fn, ft, len(pairs), law, dt, force, torque)
        f_ref, t_ref, fs_ref, fn_ref, ft_ref, slip = naive_pair_forces(pos, vel, omega, radius, pairs, fs_ref,
                                                                 kn, ks, etan, etas, mu, p_s, dt, capillary_range)
        # round-off only: the kernel is compiled with fused multiply-add and reciprocal
        # multiplication (core.jit) and carries its own spring history; measured <= 5e-12 relative
        scale = max(1.0, np.abs(f_ref).max())
        np.testing.assert_allclose(force, f_ref, rtol=1e-10, atol=1e-11 * scale)
        np.testing.assert_allclose(torque, t_ref, rtol=1e-10, atol=1e-11 * scale * 5e-3)
        np.testing.assert_allclose(fs, fs_ref, rtol=1e-10, atol=1e-11 * scale)
        np.testing.assert_allclose(fn, fn_ref, rtol=1e-10, atol=1e-11 * scale)
        np.testing.assert_allclose(ft, ft_ref, rtol=1e-10, atol=1e-11 * scale)
        touched += int(np.count_nonzero(fn_ref > 0))
        slipped += int(np.count_nonzero(slip))
        gap = np.linalg.norm(pos[pj_] - pos[pi_], axis=1) - radius[pi_] - radius[pj_]
        bridged += int(np.count_nonzero((gap >= 0.0) & (gap < capillary_range)))
        # mean-reverting random walk of the centres: overlaps wander about 2 um +- 3 um
        pos = pos0 + 0.9 * (pos - pos0) + rng.normal(0.0, 1e-6, pos.shape)
    return touched, slipped, bridged


@pytest.mark.parametrize("n_discs, p_s", [(2, 0.0), (2, 5.0), (3, 0.0), (3, 5.0)])
def test_pair_forces_equal_naive_contact_law(n_discs, p_s):
    """``pair_forces`` reproduces :func:`naive.naive_contact` (force, torque, history, N, T) step by step.

    Random velocities and spins and a random walk of the centres exercise open, sticking and
    slipping contacts; the run must contain both contact states for the comparison to mean anything.
    """
    touched, slipped, _ = _random_path_check(n_discs, seed=11 * n_discs + int(p_s), p_s=p_s)
    assert touched > 100 and slipped > 20


@pytest.mark.parametrize("n_discs", [2, 3])
def test_pair_forces_equal_naive_contact_law_with_a_capillary_range(n_discs):
    """The same with ``capillary_range = 2 um``: pairs wander between contact, bridge (gap below the
    range: ``P_s`` only, history reset) and open beyond it."""
    touched, slipped, bridged = _random_path_check(n_discs, seed=7 + n_discs, p_s=5.0, capillary_range=2e-6)
    pair_steps = 400 * n_discs * (n_discs - 1) // 2
    assert touched > 100 and slipped > 20 and bridged > 20 and touched + bridged < pair_steps - 20


def test_wall_forces_equal_naive_wall_contact():
    """``walls.wall_contact`` (every disc against every wall) reproduces :func:`naive.naive_wall_contact`
    on all four walls, with wall motion (wall friction as ``Material.wall_law`` gives it: one
    coefficient or one per wall)."""
    rng = np.random.default_rng(3)
    material = Material()
    wall = material.wall_law()
    kn_w, ks_w, etan_w, etas_w, mu_w = wall.kn, wall.ks, wall.etan, wall.etas, wall.mu
    mu_each = np.broadcast_to(np.asarray(mu_w, dtype=float), (4,))  # one value, or one per wall
    radius = np.array([R_SMALL, R_LARGE, R_SMALL, R_LARGE])
    walls = np.array([0.0, 0.02, 0.0, 0.03])
    # each disc pressed a little into one wall (and disc 0 into a corner)
    pos = np.array([[R_SMALL - 1e-6, R_SMALL - 2e-6], [0.02 - R_LARGE + 1e-6, 0.015],
                    [0.01, R_SMALL - 1e-6], [0.01, 0.03 - R_LARGE + 3e-6]])
    wall_vel = np.array([0.01, -0.02, 0.03, -0.01])
    wall_fs = np.zeros((4, 4))
    ref_fs = np.zeros((4, 4))
    dt = 2e-7
    for _ in range(300):
        vel = rng.normal(0.0, 0.01, (4, 2))
        omega = rng.normal(0.0, 5.0, 4)
        force, torque = np.zeros((4, 2)), np.zeros(4)
        load, shear, cnt = np.zeros(4), np.zeros(4), np.zeros(4, dtype=np.int64)
        wfn, wft = np.zeros((4, 4)), np.zeros((4, 4))
        reference_wall_forces((pos, vel, omega, radius, None, None, None, force, torque),
                              (walls, wall_vel, WALL_AXIS, WALL_SIDE, load, shear, cnt),
                              (None, None, None, None, None, None, wall_fs, wfn, wft),
                              wall, dt)
        f_ref, t_ref, load_ref = np.zeros((4, 2)), np.zeros(4), np.zeros(4)
        for i in range(4):
            for w, name in enumerate(WALL_NAMES):
                c = naive_wall_contact(pos[i], vel[i], omega[i], radius[i], name, walls[w], wall_vel[w],
                                       ref_fs[i, w], kn_w, ks_w, etan_w, etas_w, mu_each[w], dt)
                ref_fs[i, w] = c["fs"]
                f_ref[i] += c["f"]
                t_ref[i] += c["torque"]
                load_ref[w] += c["N"]
        np.testing.assert_allclose(force, f_ref, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(torque, t_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(wall_fs, ref_fs, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(load, load_ref, rtol=1e-12)
        assert cnt.sum() == 5


# -- adhesion: a pull of P_s separates two discs (Eq. 5) ----------------------------------------------
def _adhering_pair(material, p_s):
    kn = material.pair_law().kn
    radius = np.array([R_SMALL, R_LARGE])
    pos = np.array([[0.0, 0.0], [R_SMALL + R_LARGE - p_s / kn, 0.0]])  # at the P_s / kn equilibrium
    m, inertia = disc_mass(radius, material.density, material.thickness)
    return pos, np.zeros((2, 2)), np.zeros(2), radius, 1.0 / m, 1.0 / inertia


def test_external_force_harness_reproduces_simulation(make_two_discs):
    """With zero external force the harness of :func:`naive.leapfrog_with_external_force` equals
    ``Simulation.run`` to round-off (same force kernel, same update order; the kernel's update uses
    fused multiply-add, ``core.jit``), so what it shows under a pull is what the simulation would do."""
    sim = make_two_discs(r_i=R_SMALL, r_j=R_LARGE, gap=-1e-7, v_rel=0.3, material=Material(), dt=2e-7, p_s=5.0)
    sim.omega[:] = [30.0, -10.0]
    pos, vel, omega = sim.pos.copy(), sim.vel.copy(), sim.omega.copy()
    sim.run(600)
    leapfrog_with_external_force(pos, vel, omega, sim.radius, sim.inv_mass, sim.inv_inertia, np.zeros((2, 2)),
                                 sim.pair_law(), sim.dt, 600)
    np.testing.assert_allclose(pos, sim.pos, rtol=0, atol=1e-12 * R_SMALL)
    np.testing.assert_allclose(vel, sim.vel, rtol=0, atol=1e-9 * 0.3)
    np.testing.assert_allclose(omega, sim.omega, rtol=0, atol=1e-9 * 30.0)


@pytest.mark.parametrize("p_s", [5.0, 20.0])
def test_adhering_discs_separate_only_under_a_pull_above_ps(p_s):
    """Two discs bonded by ``P_s`` (Eq. 5) hold under a pull ``F = 0.95 P_s`` - the overlap settles
    at ``(P_s - F) / kn`` - and separate under ``F = 1.05 P_s`` (Table I dashpots, dt = 2e-7 s)."""
    material = Material()
    kn = material.pair_law().kn
    for factor, holds in ((0.95, True), (1.05, False)):
        pos, vel, omega, radius, inv_m, inv_i = _adhering_pair(material, p_s)
        f_ext = np.array([[-factor * p_s, 0.0], [factor * p_s, 0.0]])  # N, pulling apart along n = +x
        gaps = []
        for _ in range(4):
            leapfrog_with_external_force(pos, vel, omega, radius, inv_m, inv_i, f_ext, material.pair_law(p_s), 2e-7,
                                         1000)
            gaps.append(pos[1, 0] - pos[0, 0] - radius.sum())
        if holds:
            assert gaps[-1] == pytest.approx(-(1.0 - factor) * p_s / kn, rel=1e-6)
            assert abs(vel[1, 0] - vel[0, 0]) < 1e-9
        else:
            assert gaps[0] > 0.0 and np.all(np.diff(gaps) > 0.0)  # open and flying apart


def test_adhering_pair_in_simulation_settles_at_ps_over_kn(make_two_discs):
    """Two just-touching discs with ``P_s`` pull into an overlap ``P_s / kn`` and stay (no external force)."""
    sim = make_two_discs(r_i=R_SMALL, r_j=R_LARGE, gap=-1e-9, material=Material(), dt=2e-7, p_s=10.0)
    kn = sim.material.pair_law().kn
    sim.run(5000)
    overlap = sim.radius.sum() - (sim.pos[1, 0] - sim.pos[0, 0])
    assert overlap == pytest.approx(10.0 / kn, rel=1e-6)
    assert sim.contacts.pair_fn[0] == pytest.approx(10.0, rel=1e-6)


# -- critical time step --------------------------------------------------------------------------------
def test_critical_time_step_is_the_sharp_limit_of_one_contact():
    """``critical_time_step`` (the single-contact leap-frog limit with the dashpot) is sharp: a
    persistent contact (two small discs held by ``P_s``, Table I) perturbed from equilibrium
    decays at 0.99 of it and grows at 1.01 of it. Driven through the bit-identical harness,
    because ``Simulation`` refuses ``dt`` above the limit."""
    material = Material()
    p_s = 5.0
    radius = np.array([R_SMALL, R_SMALL])
    dt_c = critical_time_step(radius, material)
    kn = material.pair_law().kn
    m, inertia = disc_mass(radius, material.density, material.thickness)
    for factor, stable in ((0.99, True), (1.01, False)):
        pos = np.array([[0.0, 0.0], [2 * R_SMALL - p_s / kn, 0.0]])
        vel = np.array([[0.0, 0.0], [1e-6, 0.0]])
        omega = np.zeros(2)
        leapfrog_with_external_force(pos, vel, omega, radius, 1 / m, 1 / inertia, np.zeros((2, 2)),
                                     material.pair_law(p_s), factor * dt_c, 1000)
        v_rel = abs(vel[1, 0] - vel[0, 0])
        assert (v_rel < 1e-9) if stable else (v_rel > 1e-5)


@pytest.mark.parametrize("target", ["pair", "wall"])
def test_collision_at_critical_step_stays_bounded(make_two_discs, target):
    """At ``dt = 0.99 critical_time_step`` a Table I collision stays bounded (no growth, finite
    overlap) - but it is far from accurate: measured rebound ``e`` = 0.94-1.05 for two small
    discs (exact 0.031) and 0.47 for a disc on a platen (exact 0.058), because the explicit
    dashpot overshoots once ``eta dt / m_eff > 1`` (about 0.52 of the limit for Table I).
    At ``dt <= 0.5`` of the limit the pair's ``e`` stays within 0.03 of exact (next test)."""
    material = Material()
    dt = 0.99 * critical_time_step(np.array([R_SMALL]), material)
    v0 = 1.0
    kn, etan = material.pair_law().kn, material.pair_law().etan
    if target == "pair":
        sim = make_two_discs(gap=1e-9, v_rel=v0, material=material, dt=dt)
        _, _, x_max = collision_reference(kn, etan, _m_eff(R_SMALL, R_SMALL, material), v0)
    else:
        kn_w, etan_w = material.wall_law().kn, material.wall_law().etan
        m, _ = disc_mass(np.array([R_SMALL]), material.density, material.thickness)
        sim = Simulation([[0.1 - R_SMALL - 1e-9, 0.0]], [R_SMALL], [-0.1, 0.1, -0.1, 0.1], material=material,
                         dt=dt, vel=[[v0, 0.0]])
        _, _, x_max = collision_reference(kn_w, etan_w, float(m[0]), v0)
    worst = 0.0
    for _ in range(100):
        sim.run(1)
        if target == "pair":
            worst = max(worst, 2 * R_SMALL - (sim.pos[1, 0] - sim.pos[0, 0]))
        else:
            worst = max(worst, R_SMALL - (0.1 - sim.pos[0, 0]))
    rebound = abs(sim.vel[1, 0] - sim.vel[0, 0]) if target == "pair" else abs(sim.vel[0, 0])
    assert np.all(np.isfinite(sim.pos))
    assert rebound < 1.1 * v0
    assert worst < 3.0 * x_max


@pytest.mark.parametrize("fraction", [0.2, "paper-dt", 0.5])
def test_collision_restitution_accurate_below_half_critical_step(make_two_discs, fraction):
    """Below half the critical step the Table I two-small-disc restitution stays within 0.03 of the
    exact 0.031 whatever the contact phase (measured range at 0.5: 0.008-0.036; at the paper's
    2e-7 s, 0.017-0.033). Five collision phases relative to the step grid are tried."""
    material = Material()
    dt_c = critical_time_step(np.array([R_SMALL]), material)
    kn, etan = material.pair_law().kn, material.pair_law().etan
    t_c, e, _ = collision_reference(kn, etan, _m_eff(R_SMALL, R_SMALL, material), 1.0)
    dt = 2e-7 if fraction == "paper-dt" else fraction * dt_c  # Table I time increment, or a fraction
    for phase in np.linspace(0.0, 1.0, 5, endpoint=False):
        sim = make_two_discs(gap=phase * dt, v_rel=1.0, material=material, dt=dt)
        sim.run(int(10 * t_c / dt) + 20)
        assert sim.contacts.pair_fn[0] == 0.0
        assert abs((sim.vel[1, 0] - sim.vel[0, 0]) - e) < 0.03


def test_contact_laws_follow_the_material():
    """``Material.wall_law`` is computed once per material, a changed copy gets its own; ``pair_law``
    carries the slab values, ``P_s`` and the capillary range by name."""
    from dataclasses import replace

    m = Material()
    first = m.wall_law()
    assert m.wall_law() is first
    stiffer = replace(m, kn_pp=2 * m.kn_pp, phi_pw_deg=10.0, capillary_range=1e-4)
    assert stiffer.wall_law().mu[2] == pytest.approx(math.tan(math.radians(10.0)))
    assert first.mu[2] == pytest.approx(math.tan(math.radians(16.0)))
    law = stiffer.pair_law(5.0)
    assert law.kn == 2 * m.pair_law().kn == 2 * m.kn_pp * m.thickness
    assert (law.p_s, law.capillary_range, law.mu) == (5.0, 1e-4, m.mu_pp)
    assert stiffer.pair_law(5.0) is law and stiffer.pair_law(0.0).p_s == 0.0  # the last law is kept, per P_s
