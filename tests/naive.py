"""Slow, obviously-correct references for the DEM kernels (stumpy ``tests/naive.py`` style).

Everything here is plain Python/NumPy written straight from the formulas, with no cell lists
and no cleverness, so that a disagreement with a kernel points at the kernel; only
:func:`run_steps_reference` is compiled, as the kernel it must match bit for bit is.

* :func:`naive_pairs` - O(N^2) Verlet pair search.
* :func:`naive_contact` / :func:`naive_pair_forces` / :func:`naive_wall_contact` - the contact law
  of seed section 3.1 and Eq. 5, 7-8 for one pair, with the sign conventions of
  ``dem_lab/core/contact_law.py`` and its capillary-range option (a bridge across a small gap).
* :func:`collision_reference` / :func:`integrate_collision` - the head-on collision of the linear
  spring-dashpot with the no-tension clip, closed form (Schwager & Poeschel 2007) and by RK4.
* :func:`leapfrog_with_external_force` - the integrator of ``dem_lab/core/integrator.py`` for a
  handful of free discs (no walls) with a constant external force per disc, built from the
  real ``pair_forces`` kernel; used to pull adhering discs apart.
* :func:`reference_wall_forces` / :func:`run_steps_reference` - the step kernel written plainly
  (every disc against every wall, one disc after another, no disc ranges or wall candidates),
  compiled like the real one so that it must agree bit for bit; built from the core's one-pair,
  one-wall and one-disc functions, which the other references here check against the formulas.
* :func:`naive_minimum_image` / :func:`naive_periodic_pairs` - the nearest image by trying every
  image near the cell, and the O(N^2) Verlet pairs of a periodic cell with it.
* :func:`run_steps_periodic_reference` - the step kernel in a periodic cell written plainly: a new
  Verlet list at every step, every pair, one disc after another, the cell's shape after each step.

Units are SI for the slab of out-of-plane thickness ``t``: stiffness N/m, dashpot N s/m,
forces N, lengths m, times s (``Material.pair_law``, ``Material.wall_law``).
"""

from __future__ import annotations

import math

import numpy as np

from dem_lab.core import periodic
from dem_lab.core.contact_law import PairLaw, pair_forces
from dem_lab.core.integrator import advance_disc
from dem_lab.core.jit import kernel
from dem_lab.core.neighbours import rebuild_verlet
from dem_lab.core.stepping import STATUS_ESCAPED, STATUS_NONFINITE, STATUS_OK, STATUS_OVERFLOW
from dem_lab.core.walls import WallLaw, wall_contact


# -- neighbour search -----------------------------------------------------------------------------
def naive_pairs(pos, radius, skin):
    """Sorted list of pairs ``(i, j)``, ``i < j``, with ``|x_j - x_i| < r_i + r_j + skin`` (m)."""
    pos = np.asarray(pos, dtype=float)
    radius = np.asarray(radius, dtype=float)
    out = []
    n = len(radius)
    for i in range(n):
        for j in range(i + 1, n):
            dx = pos[j, 0] - pos[i, 0]
            dy = pos[j, 1] - pos[i, 1]
            reach = radius[i] + radius[j] + skin
            if dx * dx + dy * dy < reach * reach:
                out.append((i, j))
    return out


def naive_transfer(old_pairs, old_fs, new_pairs):
    """Tangential history of ``new_pairs``: the old value where the pair existed, else 0 (N)."""
    table = dict(zip(map(tuple, old_pairs), old_fs, strict=True))
    return [table.get(tuple(p), 0.0) for p in new_pairs]


# -- contact law ---------------------------------------------------------------------------------
def naive_contact(xi, xj, vi, vj, wi, wj, ri, rj, fs_old, kn, ks, etan, etas, mu, p_s, dt, capillary_range=0.0):
    """One particle-particle contact (seed section 3.1, Eq. 5, 7-8); returns a dict.

    ``n`` points from i to j, ``t = (-n_y, n_x)``; overlap ``delta = r_i + r_j - |x_j - x_i|``;
    ``v_t = (v_j - v_i) . t - (w_i r_i + w_j r_j)``.
    Normal: ``N = max(kn delta + etan d(delta)/dt, 0)`` (no tension). Tangential: spring
    ``s = s_old + ks v_t dt``, trial ``T = s + etas v_t``; if ``|T| > mu (N + P_s)`` (Eq. 8)
    then ``T = s = sign(T) mu (N + P_s)``. Force on i ``-(N - P_s) n + T t`` (Eq. 5: P_s
    along the line of centres), on j the opposite; torques ``r_i T`` and ``r_j T``.
    An open pair (``delta <= 0``) carries nothing and forgets its spring, except a bridged one: gap
    ``-delta`` in ``[0, capillary_range)`` pulls i towards j with ``P_s n`` (j: ``-P_s n``), nothing else.
    """
    dx, dy = xj[0] - xi[0], xj[1] - xi[1]
    dist = math.sqrt(dx * dx + dy * dy)
    overlap = ri + rj - dist
    zero = {"fi": (0.0, 0.0), "fj": (0.0, 0.0), "ti": 0.0, "tj": 0.0, "fs": 0.0, "N": 0.0, "T": 0.0,
            "slip": False}
    if overlap <= 0.0:
        if -overlap < capillary_range:
            fi = (p_s * dx / dist, p_s * dy / dist)
            return {**zero, "fi": fi, "fj": (-fi[0], -fi[1])}
        return zero
    n = (dx / dist, dy / dist)
    t = (-n[1], n[0])
    dv = (vj[0] - vi[0], vj[1] - vi[1])
    v_n = dv[0] * n[0] + dv[1] * n[1]
    v_t = dv[0] * t[0] + dv[1] * t[1] - (wi * ri + wj * rj)
    overlap_rate = -v_n
    N = max(kn * overlap + etan * overlap_rate, 0.0)
    spring = fs_old + ks * v_t * dt
    T = spring + etas * v_t
    limit = mu * (N + p_s)
    slip = abs(T) > limit
    if slip:
        T = math.copysign(limit, T)
        spring = T
    fi = (-(N - p_s) * n[0] + T * t[0], -(N - p_s) * n[1] + T * t[1])
    return {"fi": fi, "fj": (-fi[0], -fi[1]), "ti": ri * T, "tj": rj * T, "fs": spring, "N": N, "T": T,
            "slip": slip}


def naive_pair_forces(pos, vel, omega, radius, pairs, fs, kn, ks, etan, etas, mu, p_s, dt, capillary_range=0.0):
    """Apply :func:`naive_contact` to every pair; return ``(force, torque, fs_new, N, T, slip)``."""
    n = len(radius)
    force = np.zeros((n, 2))
    torque = np.zeros(n)
    fs_new, fn, ft, slip = [], [], [], []
    for (i, j), s in zip(pairs, fs, strict=True):
        c = naive_contact(pos[i], pos[j], vel[i], vel[j], omega[i], omega[j], radius[i], radius[j], s,
                          kn, ks, etan, etas, mu, p_s, dt, capillary_range)
        force[i] += c["fi"]
        force[j] += c["fj"]
        torque[i] += c["ti"]
        torque[j] += c["tj"]
        fs_new.append(c["fs"])
        fn.append(c["N"])
        ft.append(c["T"])
        slip.append(c["slip"])
    return force, torque, np.array(fs_new), np.array(fn), np.array(ft), np.array(slip)


def naive_wall_contact(x, v, w, r, wall_name, wall_coord, wall_speed, fs_old, kn, ks, etan, etas, mu, dt):
    """One disc against an axis-aligned rigid wall of infinite mass (no adhesion); returns a dict.

    The wall plays body j: ``n`` is the unit normal from the disc towards the wall, the wall's
    velocity is ``wall_speed`` (m/s) along its own axis, and the law is that of
    :func:`naive_contact` with ``P_s = 0`` and a wall radius of zero.
    """
    axis, n = {"left": (0, (-1.0, 0.0)), "right": (0, (1.0, 0.0)),
               "bottom": (1, (0.0, -1.0)), "top": (1, (0.0, 1.0))}[wall_name]
    gap = (wall_coord - x[axis]) * (n[axis])  # distance from centre to wall along n
    overlap = r - gap
    if overlap <= 0.0:
        return {"f": (0.0, 0.0), "torque": 0.0, "fs": 0.0, "N": 0.0, "T": 0.0}
    t = (-n[1], n[0])
    vw = (wall_speed, 0.0) if axis == 0 else (0.0, wall_speed)
    dv = (vw[0] - v[0], vw[1] - v[1])
    v_n = dv[0] * n[0] + dv[1] * n[1]
    v_t = dv[0] * t[0] + dv[1] * t[1] - w * r
    N = max(kn * overlap - etan * v_n, 0.0)
    spring = fs_old + ks * v_t * dt
    T = spring + etas * v_t
    if abs(T) > mu * N:
        T = math.copysign(mu * N, T)
        spring = T
    f = (-N * n[0] + T * t[0], -N * n[1] + T * t[1])
    return {"f": f, "torque": r * T, "fs": spring, "N": N, "T": T}


# -- head-on collision of the linear spring-dashpot -------------------------------------------------
def collision_reference(k, eta, m_eff, v0):
    """Contact duration ``t_c`` (s) and restitution ``e`` of ``m x'' = -k x - eta x'``, ``x(0) = 0``,
    ``x'(0) = v0``, where the contact ends when the force ``k x + eta x'`` first reaches 0.

    Schwager & Poeschel, Phys. Rev. E 75, 051304 (2007): with ``beta = eta / (2 m_eff)`` and
    ``w0^2 = k / m_eff``,

    * underdamped (``beta < w0``), ``omega = sqrt(w0^2 - beta^2)``:
      ``t_c = (pi - arctan(2 beta omega / (omega^2 - beta^2))) / omega`` (``atan2`` branch when
      ``omega < beta``), ``x(t) = v0 / omega exp(-beta t) sin(omega t)``;
    * overdamped (``beta > w0``), roots ``s_1,2 = -beta +- sqrt(beta^2 - w0^2)``:
      ``x(t) = v0 (exp(s1 t) - exp(s2 t)) / (s1 - s2)`` and the force vanishes at
      ``t_c = ln((s2 + a) / (s1 + a)) / (s1 - s2)`` with ``a = k / eta``.

    ``e = -x'(t_c) / v0`` (the no-tension clip: after ``t_c`` the bodies fly apart freely).
    Returns ``(t_c, e, x_max)`` with ``x_max`` the largest overlap (m).
    """
    beta = eta / (2.0 * m_eff)
    w0sq = k / m_eff
    if beta * beta < w0sq:
        om = math.sqrt(w0sq - beta * beta)
        t_c = (math.pi - math.atan2(2.0 * beta * om, om * om - beta * beta)) / om

        def x(t):
            return v0 / om * math.exp(-beta * t) * math.sin(om * t)

        def xd(t):
            return v0 * math.exp(-beta * t) * (math.cos(om * t) - beta / om * math.sin(om * t))

        t_max = math.atan2(om, beta) / om
    else:
        root = math.sqrt(beta * beta - w0sq)
        s1, s2 = -beta + root, -beta - root
        a = k / eta
        t_c = math.log((s2 + a) / (s1 + a)) / (s1 - s2)

        def x(t):
            return v0 * (math.exp(s1 * t) - math.exp(s2 * t)) / (s1 - s2)

        def xd(t):
            return v0 * (s1 * math.exp(s1 * t) - s2 * math.exp(s2 * t)) / (s1 - s2)

        t_max = math.log(s2 / s1) / (s1 - s2)
    return t_c, -xd(t_c) / v0, x(min(t_max, t_c))


def integrate_collision(k, eta, m_eff, v0, dt):
    """RK4 integration of the same collision; returns ``(t_c, e)`` (force-zero by linear interpolation).

    An independent check of :func:`collision_reference` (no closed form used).
    """
    def rhs(x, v):
        return v, -(k * x + eta * v) / m_eff

    x, v, t = 0.0, v0, 0.0
    f_old = eta * v0
    while True:
        k1 = rhs(x, v)
        k2 = rhs(x + 0.5 * dt * k1[0], v + 0.5 * dt * k1[1])
        k3 = rhs(x + 0.5 * dt * k2[0], v + 0.5 * dt * k2[1])
        k4 = rhs(x + dt * k3[0], v + dt * k3[1])
        xn = x + dt / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        vn = v + dt / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        f_new = k * xn + eta * vn
        if f_new <= 0.0:
            s = f_old / (f_old - f_new)
            return t + s * dt, -(v + s * (vn - v)) / v0
        x, v, t, f_old = xn, vn, t + dt, f_new


# -- a small integrator harness with an external force --------------------------------------------
def leapfrog_with_external_force(pos, vel, omega, radius, inv_mass, inv_inertia, f_ext, law, dt, n_steps,
                                 pair_fs=None):
    """Advance free discs (no walls) ``n_steps`` leap-frog steps with a constant external force.

    The same update as ``integrator.advance_disc`` (forces at ``x_n`` with dashpots at
    ``v_{n-1/2}``, then ``v += F (1/m) dt``, ``x += v dt``, in the kernel's operation order so
    that with ``f_ext = 0`` it reproduces ``Simulation.run`` to round-off), with contact forces from the real
    :func:`dem_lab.core.contact_law.pair_forces` kernel over *all* pairs (no Verlet list, so no
    neighbour search is involved) plus ``f_ext`` (N, shape (N, 2)) on every disc. ``law`` is the pair law
    (``Material.pair_law(p_s)``). Arrays change in place; returns the
    pair table
    ``(pair_i, pair_j, pair_fs, pair_fn, pair_ft)``.
    """
    n = len(radius)
    pi_, pj_ = np.triu_indices(n, 1)
    pair_i = np.ascontiguousarray(pi_, dtype=np.int64)
    pair_j = np.ascontiguousarray(pj_, dtype=np.int64)
    fs = np.zeros(pair_i.size) if pair_fs is None else pair_fs
    fn = np.zeros(pair_i.size)
    ft = np.zeros(pair_i.size)
    force = np.zeros((n, 2))
    torque = np.zeros(n)
    for _ in range(n_steps):
        force[:] = 0.0
        torque[:] = 0.0
        pair_forces(pos, vel, omega, radius, pair_i, pair_j, fs, fn, ft, pair_i.size, law, dt, force, torque)
        force += f_ext
        vel += force * inv_mass[:, None] * dt
        pos += vel * dt
        omega += torque * inv_inertia * dt
    return pair_i, pair_j, fs, fn, ft


# -- the step kernel, plainly ------------------------------------------------------------------------
@kernel
def reference_wall_forces(discs, walls, contacts, wall_law, dt):
    """Add every disc's contacts with every wall (``walls.wall_contact``) to ``force``/``torque``, store
    each disc-wall history and forces, and set the wall sums ``wall_load``, ``wall_shear``,
    ``wall_contacts`` (arguments as ``stepping.run_steps``)."""
    pos, vel, omega, radius, force, torque = discs[0], discs[1], discs[2], discs[3], discs[7], discs[8]
    wall_pos, wall_vel, wall_axis, wall_side, wall_load, wall_shear, wall_contacts = walls[:7]
    wall_fs, wall_fn, wall_ft = contacts[6], contacts[7], contacts[8]
    wall_load[:] = 0.0
    wall_shear[:] = 0.0
    wall_contacts[:] = 0
    for i in range(pos.shape[0]):
        for w in range(4):
            touching, fx, fy, t_force, spring, n_force = wall_contact(
                pos, vel, omega, radius[i], i, w, wall_pos, wall_vel, wall_axis, wall_side, wall_fs[i, w], wall_law, dt)
            wall_fs[i, w] = spring
            wall_fn[i, w] = n_force
            wall_ft[i, w] = t_force
            if touching:
                force[i, 0] += fx
                force[i, 1] += fy
                torque[i] += radius[i] * t_force
                wall_load[w] += n_force
                wall_shear[w] += t_force
                wall_contacts[w] += 1


@kernel
def run_steps_reference(discs, walls, contacts, params, n_steps, force_rebuild, info):
    """``stepping.run_steps`` (same arguments, less ``n_ranges``), one step at a time: rebuild,
    every pair, every disc against every wall, the wall sums, then every disc's update. The Verlet list
    holds the pairs within ``skin + capillary_range`` of touching."""
    pos, vel, omega, radius, inv_mass, inv_inertia, pos_ref, force, torque = discs
    wall_pos, wall_vel, wall_axis, wall_side, wall_load, wall_shear, wall_contacts, wall_load_mean = walls
    pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs_io, wall_fs, wall_fn, wall_ft = contacts
    pair_values, wall_values, dt, alpha, skin = params
    pair_law, wall_law = PairLaw(*pair_values), WallLaw(*wall_values)
    n = pos.shape[0]
    n_pairs = n_pairs_io[0]
    half_skin2 = 0.25 * skin * skin
    need_rebuild = force_rebuild
    info[:] = 0
    load_sum = np.zeros(4)
    for step in range(n_steps + 1):
        if need_rebuild:
            count = rebuild_verlet(pos, radius, skin + pair_law.capillary_range, pair_i, pair_j, pair_fs, pair_fn,
                                   pair_ft, n_pairs, pos_ref)
            if count < 0:
                info[1] = STATUS_OVERFLOW
                info[2] = -count
                break
            info[3] += 1
            n_pairs = count
            need_rebuild = False
        if step == n_steps:  # the last rebuild leaves a valid list for measurements
            break
        force[:, :] = 0.0
        torque[:] = 0.0
        pair_forces(pos, vel, omega, radius, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs, pair_law, dt,
                    force, torque)
        reference_wall_forces(discs, walls, contacts, wall_law, dt)
        for w in range(4):
            load_sum[w] += wall_load[w]
            wall_load_mean[w] = load_sum[w] / (step + 1)
        moved = 0.0
        for i in range(n):
            x, y, vx, vy, w_i = advance_disc(pos, vel, omega, inv_mass, inv_inertia, i, force[i, 0], force[i, 1],
                                             torque[i], alpha, dt)
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(vx) and math.isfinite(vy)
                    and math.isfinite(w_i)):
                info[0], info[1], info[2] = step + 1, STATUS_NONFINITE, i
                n_pairs_io[0] = n_pairs
                return
            ddx = x - pos_ref[i, 0]
            ddy = y - pos_ref[i, 1]
            moved = max(moved, ddx * ddx + ddy * ddy)
        for w in range(4):
            wall_pos[w] += wall_vel[w] * dt
        for i in range(n):
            for w in range(4):
                if wall_side[w] * (pos[i, wall_axis[w]] - wall_pos[w]) < 0.0:
                    info[0], info[1], info[2] = step + 1, STATUS_ESCAPED, i
                    n_pairs_io[0] = n_pairs
                    return
        need_rebuild = moved > half_skin2
        info[0] = step + 1
    n_pairs_io[0] = n_pairs


# -- the periodic cell -------------------------------------------------------------------------------
def naive_minimum_image(d, h, reach=3):
    """The shortest of ``d + h k`` (m) over the integer vectors ``k`` with ``|k_a| <= reach``."""
    h = np.asarray(h, dtype=float)
    best = None
    for kx in range(-reach, reach + 1):
        for ky in range(-reach, reach + 1):
            c = np.asarray(d, dtype=float) + h @ np.array([kx, ky], dtype=float)
            if best is None or c @ c < best @ best:
                best = c
    return best


def naive_periodic_pairs(pos, radius, skin, h, reach=3):
    """Sorted pairs ``(i, j)``, ``i < j``, whose nearest images are closer than ``r_i + r_j + skin`` (m): the
    O(N^2) search of :func:`naive_minimum_image` (every pair against every image ``|k_a| <= reach``), done
    for all ``j > i`` of a disc at once."""
    pos, radius, h = np.asarray(pos, dtype=float), np.asarray(radius, dtype=float), np.asarray(h, dtype=float)
    k = np.array([(kx, ky) for kx in range(-reach, reach + 1) for ky in range(-reach, reach + 1)], dtype=float)
    shifts = k @ h.T                                        # (images, 2)
    out = []
    n = len(radius)
    for i in range(n):
        d = pos[i + 1:] - pos[i]                            # (n - i - 1, 2)
        c = d[:, None, :] + shifts[None, :, :]              # every image of every j
        nearest = np.min(np.einsum("jkx,jkx->jk", c, c), axis=1)
        hit = np.flatnonzero(nearest < (radius[i] + radius[i + 1:] + skin) ** 2)
        out += [(i, i + 1 + int(j)) for j in hit]
    return out


def naive_cell_love_weber(sim):
    """The Love-Weber sum ``sum_c f_i (x) d`` (N m, 2 x 2, tension positive) of a ``PeriodicSimulation``'s
    touching pairs with branch vectors by :func:`naive_minimum_image`, and their number."""
    c = sim.contacts
    lw = np.zeros((2, 2))
    touching = 0
    for q in range(int(c.n_pairs[0])):
        i, j = c.pair_i[q], c.pair_j[q]
        d = naive_minimum_image(sim.pos[j] - sim.pos[i], sim.cell_h)
        dist = np.linalg.norm(d)
        if dist >= sim.radius[i] + sim.radius[j]:
            continue
        touching += 1
        n = d / dist
        f_i = -(c.pair_fn[q] - sim.p_s) * n + c.pair_ft[q] * np.array([-n[1], n[0]])
        lw += np.outer(f_i, d)
    return lw, touching


@kernel
def run_steps_periodic_reference(discs, cell, contacts, params, n_steps, force_rebuild, info):
    """``stepping.run_steps`` in a periodic cell (same arguments, less ``n_ranges``), one step at a time:
    a new Verlet list (``periodic.rebuild_pairs``, which carries the history), the frame of the step
    from the cell's shape, every pair, every disc carried by the deformation and advanced, then the
    cell's new shape. No displacement test: the list is rebuilt at every step."""
    pos, vel, omega, radius, inv_mass, inv_inertia, pos_ref, force, torque = discs
    h, grad = cell[0], cell[1]
    pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs_io = (contacts[0], contacts[1], contacts[2], contacts[3],
                                                              contacts[4], contacts[5])
    pair_values, _, dt, alpha, skin = params
    pair_law = PairLaw(*pair_values)
    n = pos.shape[0]
    n_pairs = n_pairs_io[0]
    info[:] = 0
    h_next = np.empty((2, 2))
    for step in range(n_steps):
        count, status = periodic.rebuild_pairs(cell, discs, contacts, skin, n_pairs)
        if status != STATUS_OK:
            info[1], info[2] = status, count
            break
        info[3] += 1
        n_pairs = count
        frame = periodic.new_frame(h, grad, dt, 2.0 * radius.max() + skin)
        force[:, :] = 0.0
        torque[:] = 0.0
        pair_forces(pos, vel, omega, radius, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs, pair_law, dt,
                    force, torque, frame)
        for i in range(n):
            pos[i, 0], pos[i, 1] = periodic.carry(frame, pos[i, 0], pos[i, 1])
            x, y, vx, vy, w_i = advance_disc(pos, vel, omega, inv_mass, inv_inertia, i, force[i, 0], force[i, 1],
                                             torque[i], alpha, dt)
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(vx) and math.isfinite(vy)
                    and math.isfinite(w_i)):
                info[0], info[1], info[2] = step + 1, STATUS_NONFINITE, i
                n_pairs_io[0] = n_pairs
                return
        periodic.next_shape(frame, h, h_next)
        h[:, :] = h_next
        info[0] = step + 1
    n_pairs_io[0] = n_pairs
