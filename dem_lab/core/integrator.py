"""Central-difference (leap-frog) time integration of discs with 3 degrees of freedom.

Seed section 3.1: forces from overlaps and spring/dashpot history, Newton's law per disc, new
velocities and positions by central-difference explicit integration, then contacts
re-evaluated. Per step ``n``:

    F_n      = contact forces at x_n, dashpots at v_{n-1/2}
    v_{n+1/2} = v_{n-1/2} + dt F_n^damped / m,      omega likewise with torque / I
    x_{n+1}   = x_n + dt v_{n+1/2};  walls move by dt * wall_vel.

``F^damped`` optionally applies Cundall's non-viscous local damping
``F_k <- F_k - alpha |F_k| sign(v_k)`` per degree of freedom (Yade ``NewtonIntegrator``);
``alpha = 0`` is the paper's model (contact dashpots only).

The kernel :func:`run_steps` runs many steps inside one compiled call, rebuilding the Verlet
list when a disc has moved more than ``skin / 2``. It never raises: it reports through
``info = [steps_done, status, detail, rebuilds]`` with ``status`` one of the ``STATUS_*``
codes so that Python can grow the contact table, or raise an error naming the step and disc.
"""

from __future__ import annotations

import math

import numpy as np

from .contact_law import normal_force, tangential_force
from .jit import kernel
from .neighbours import build_pairs, match_pairs
from .walls import wall_overlap

STATUS_OK = 0
STATUS_OVERFLOW = 1   # detail = number of pairs the Verlet list needs
STATUS_NONFINITE = 2  # detail = index of the first disc with a non-finite state
STATUS_ESCAPED = 3    # detail = index of the first disc whose centre left the walls


@kernel(inline="always")
def pair_contact(pos, vel, omega, radius, i, j, spring_old, kn, ks, etan, etas, mu, p_s, dt):
    """Contact of discs ``i`` and ``j`` (unsigned indices) from their state (seed Eq. 5, 7-8).

    Returns ``(touching, fx, fy, T, spring, N)``: the force ``(fx, fy)`` on ``i`` (``-(fx, fy)``
    on ``j``), the tangential force ``T`` (torque ``r T`` on each disc), the new tangential
    history and the normal force without ``P_s``; all zero for an open pair. Every kernel
    computes a pair through this one function, so a pair evaluated twice (by the two threads
    owning its discs, ``parallel``) gives the same bits. See ``contact_law`` for the signs.
    """
    dx = pos[j, 0] - pos[i, 0]
    dy = pos[j, 1] - pos[i, 1]
    dist2 = dx * dx + dy * dy
    reach = radius[i] + radius[j]
    if dist2 >= reach * reach:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    dist = math.sqrt(dist2)
    nx = dx / dist
    ny = dy / dist
    dvx = vel[j, 0] - vel[i, 0]
    dvy = vel[j, 1] - vel[i, 1]
    v_n = dvx * nx + dvy * ny
    v_t = -dvx * ny + dvy * nx - (omega[i] * radius[i] + omega[j] * radius[j])
    n_force = normal_force(reach - dist, -v_n, kn, etan)
    t_force, spring, _ = tangential_force(spring_old, v_t, ks, etas, mu * (n_force + p_s), dt)
    net_n = n_force - p_s
    return True, -net_n * nx - t_force * ny, -net_n * ny + t_force * nx, t_force, spring, n_force


@kernel
def pair_forces(pos, vel, omega, radius, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs,
                kn, ks, etan, etas, mu, p_s, dt, force, torque):
    """Accumulate particle-particle forces of the Verlet pairs (seed Eq. 5, 7-8; :func:`pair_contact`).

    Updates the tangential history ``pair_fs`` and stores the normal force ``N`` (``pair_fn``,
    without ``P_s``) and the tangential force ``T`` (``pair_ft``) of every pair; open pairs get
    zeros. See ``contact_law`` for the sign conventions.
    """
    for k in range(n_pairs):
        # unsigned: a signed index costs a negative-index fix-up at each of the ~20 array reads
        i = np.uint64(pair_i[k])
        j = np.uint64(pair_j[k])
        touching, fx, fy, t_force, spring, n_force = pair_contact(pos, vel, omega, radius, i, j, pair_fs[k],
                                                                 kn, ks, etan, etas, mu, p_s, dt)
        pair_fs[k] = spring
        pair_fn[k] = n_force
        pair_ft[k] = t_force
        if touching:
            force[i, 0] += fx
            force[i, 1] += fy
            force[j, 0] -= fx
            force[j, 1] -= fy
            torque[i] += radius[i] * t_force
            torque[j] += radius[j] * t_force


@kernel
def wall_forces(pos, vel, omega, radius, wall_pos, wall_vel, wall_axis, wall_side,
                wall_fs, wall_fn, wall_ft, kn, ks, etan, etas, mu, dt,
                force, torque, wall_load, wall_shear, wall_contacts):
    """Accumulate disc-wall forces; wall ``w`` behaves as a body of infinite mass.

    ``mu`` is an array of the four walls' friction coefficients (lateral walls may differ from
    the platens, see ``Material.phi_lateral_deg``).

    ``wall_load[w]`` is the sum of normal forces the discs push on wall ``w`` (N, compression
    positive), ``wall_shear[w]`` the sum of tangential forces, ``wall_contacts[w]`` the count.
    """
    n = pos.shape[0]
    for i in range(n):
        for w in range(4):
            ax = wall_axis[w]
            side = wall_side[w]
            overlap = wall_overlap(pos[i, ax], radius[i], wall_pos[w], side)
            if overlap <= 0.0:
                wall_fs[i, w] = 0.0
                wall_fn[i, w] = 0.0
                wall_ft[i, w] = 0.0
                continue
            # unit normal from the disc towards the wall
            nx = -side if ax == 0 else 0.0
            ny = -side if ax == 1 else 0.0
            dvx = (wall_vel[w] if ax == 0 else 0.0) - vel[i, 0]
            dvy = (wall_vel[w] if ax == 1 else 0.0) - vel[i, 1]
            v_n = dvx * nx + dvy * ny
            v_t = -dvx * ny + dvy * nx - omega[i] * radius[i]
            n_force = normal_force(overlap, -v_n, kn, etan)
            t_force, spring, _ = tangential_force(wall_fs[i, w], v_t, ks, etas, mu[w] * n_force, dt)
            wall_fs[i, w] = spring
            wall_fn[i, w] = n_force
            wall_ft[i, w] = t_force
            force[i, 0] += -n_force * nx - t_force * ny
            force[i, 1] += -n_force * ny + t_force * nx
            torque[i] += radius[i] * t_force
            wall_load[w] += n_force
            wall_shear[w] += t_force
            wall_contacts[w] += 1


@kernel
def _rebuild(pos, radius, skin, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs, pos_ref, info):
    """Rebuild the Verlet list in place, carrying each surviving pair's tangential history and
    last forces; return the new count. The kernels' bookkeeping goes with it: ``pos_ref`` is
    reset to ``pos`` and the rebuild counted in ``info[3]``; if the capacity is too small nothing
    changes, ``info`` reports ``STATUS_OVERFLOW`` with the count needed, and ``-needed`` is
    returned."""
    n = pos.shape[0]
    cap = pair_i.shape[0]
    new_i = np.empty(cap, dtype=np.int64)
    new_j = np.empty(cap, dtype=np.int64)
    count = build_pairs(pos, radius, skin, pos[:, 0].min(), pos[:, 1].min(), pos[:, 0].max(),
                        pos[:, 1].max(), new_i, new_j)
    if count > cap:
        info[1] = STATUS_OVERFLOW
        info[2] = count
        return -count
    idx = match_pairs(pair_i, pair_j, n_pairs, new_i, new_j, count, n)
    for values in (pair_fs, pair_fn, pair_ft):
        carried = np.zeros(count)
        for b in range(count):
            if idx[b] >= 0:
                carried[b] = values[idx[b]]
        values[:count] = carried
    pair_i[:count] = new_i[:count]
    pair_j[:count] = new_j[:count]
    pos_ref[:, :] = pos
    info[3] += 1
    return count


@kernel
def _stop(info, n_pairs_io, n_pairs, steps_done, status, detail):
    """Record an early end of a step kernel: ``info = [steps_done, status, detail, ...]`` and the
    pair count the list holds."""
    info[0] = steps_done
    info[1] = status
    info[2] = detail
    n_pairs_io[0] = n_pairs


@kernel
def run_steps(pos, vel, omega, radius, inv_mass, inv_inertia, wall_pos, wall_vel,
              wall_axis, wall_side, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs_io,
              wall_fs, wall_fn, wall_ft, pos_ref,
              kn, ks, etan, etas, mu, kn_w, ks_w, etan_w, etas_w, mu_w, p_s,
              dt, alpha, skin, n_steps, force_rebuild,
              force, torque, wall_load, wall_shear, wall_contacts, wall_load_mean, info):
    """Advance ``n_steps`` leap-frog steps (see module docstring); state arrays change in place.

    Parameters are scalars in SI for the slab (``Material.contact_params``). After return,
    ``force``/``torque`` hold the undamped contact forces of the last step, ``wall_load`` etc.
    the last step's wall sums, ``wall_load_mean`` the wall loads averaged over the steps of this
    call (the servo reads it: one step's load on a wall with few contacts is noisy), and
    ``info = [steps_done, status, detail, rebuilds]``.
    """
    n = pos.shape[0]
    n_pairs = n_pairs_io[0]
    half_skin2 = 0.25 * skin * skin
    need_rebuild = force_rebuild
    info[0] = 0
    info[1] = STATUS_OK
    info[2] = 0
    info[3] = 0
    load_sum = np.zeros(4)
    for step in range(n_steps):
        if need_rebuild:
            count = _rebuild(pos, radius, skin, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs, pos_ref, info)
            if count < 0:
                n_pairs_io[0] = n_pairs
                return
            n_pairs = count
            need_rebuild = False
        force[:, :] = 0.0
        torque[:] = 0.0
        wall_load[:] = 0.0
        wall_shear[:] = 0.0
        wall_contacts[:] = 0
        pair_forces(pos, vel, omega, radius, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs,
                    kn, ks, etan, etas, mu, p_s, dt, force, torque)
        wall_forces(pos, vel, omega, radius, wall_pos, wall_vel, wall_axis, wall_side,
                    wall_fs, wall_fn, wall_ft, kn_w, ks_w, etan_w, etas_w, mu_w, dt,
                    force, torque, wall_load, wall_shear, wall_contacts)
        for w in range(4):
            load_sum[w] += wall_load[w]
            wall_load_mean[w] = load_sum[w] / (step + 1)
        max_d2 = 0.0
        for i in range(n):
            for a in range(2):
                f = force[i, a]
                if alpha > 0.0 and vel[i, a] != 0.0:
                    f -= alpha * abs(f) * math.copysign(1.0, vel[i, a])
                vel[i, a] += f * inv_mass[i] * dt
                pos[i, a] += vel[i, a] * dt
            m = torque[i]
            if alpha > 0.0 and omega[i] != 0.0:
                m -= alpha * abs(m) * math.copysign(1.0, omega[i])
            omega[i] += m * inv_inertia[i] * dt
            if not (math.isfinite(pos[i, 0]) and math.isfinite(pos[i, 1])
                    and math.isfinite(vel[i, 0]) and math.isfinite(vel[i, 1])
                    and math.isfinite(omega[i])):
                _stop(info, n_pairs_io, n_pairs, step + 1, STATUS_NONFINITE, i)
                return
            ddx = pos[i, 0] - pos_ref[i, 0]
            ddy = pos[i, 1] - pos_ref[i, 1]
            d2 = ddx * ddx + ddy * ddy
            if d2 > max_d2:
                max_d2 = d2
        for w in range(4):
            wall_pos[w] += wall_vel[w] * dt
        for i in range(n):
            for w in range(4):
                if wall_side[w] * (pos[i, wall_axis[w]] - wall_pos[w]) < 0.0:
                    _stop(info, n_pairs_io, n_pairs, step + 1, STATUS_ESCAPED, i)
                    return
        if max_d2 > half_skin2:
            need_rebuild = True
        info[0] = step + 1
    n_pairs_io[0] = n_pairs
    if need_rebuild:
        # leave a valid list behind so measurements after the call see every contact
        count = _rebuild(pos, radius, skin, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs, pos_ref, info)
        if count >= 0:
            n_pairs_io[0] = count


def single_contact_dt_limit(k: float, eta: float, m_eff: float) -> float:
    """Largest stable ``dt`` (s) of one spring-dashpot contact under this integrator.

    For ``m x'' = -k x - eta x'`` with the dashpot evaluated at ``v_{n-1/2}``, the leap-frog
    amplification matrix has ``det = 1 - c dt`` and ``trace = 2 - w^2 dt^2 - c dt``
    (``w^2 = k / m_eff``, ``c = eta / m_eff``); the Jury conditions give stability iff
    ``w^2 dt^2 + 2 c dt < 4``, i.e. ``dt < 2 (sqrt(1 + zeta^2) - zeta) / w`` with
    ``zeta = eta / (2 sqrt(k m_eff))`` (the classical damped central-difference limit).
    """
    w = math.sqrt(k / m_eff)
    zeta = eta / (2.0 * math.sqrt(k * m_eff))
    return 2.0 * (math.sqrt(1.0 + zeta * zeta) - zeta) / w
