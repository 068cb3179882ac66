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

:func:`advance_disc` is that update for one disc, inlined into every kernel that moves discs;
:func:`advance_range` adds the wall contacts of a range of discs to their pair forces and
advances them (the serial step kernel calls it on all discs, the parallel one on each thread's
range). The step loop itself is ``stepping.run_steps``.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import kernel
from .walls import wall_contact


@kernel(inline="always")
def advance_disc(pos, vel, omega, inv_mass, inv_inertia, p, fx, fy, m, alpha, dt):
    """One leap-frog step of disc ``p`` under force ``(fx, fy)`` and torque ``m``, each degree of
    freedom with Cundall's damping ``F - alpha |F| sign(v)`` (module docstring); writes and
    returns its new ``(x, y, vx, vy, omega)``."""
    vx = vel[p, 0]
    vy = vel[p, 1]
    w = omega[p]
    if alpha > 0.0 and vx != 0.0:
        fx -= alpha * abs(fx) * math.copysign(1.0, vx)
    if alpha > 0.0 and vy != 0.0:
        fy -= alpha * abs(fy) * math.copysign(1.0, vy)
    if alpha > 0.0 and w != 0.0:
        m -= alpha * abs(m) * math.copysign(1.0, w)
    vx += fx * inv_mass[p] * dt
    vy += fy * inv_mass[p] * dt
    w += m * inv_inertia[p] * dt
    x = pos[p, 0] + vx * dt
    y = pos[p, 1] + vy * dt
    vel[p, 0] = vx
    vel[p, 1] = vy
    omega[p] = w
    pos[p, 0] = x
    pos[p, 1] = y
    return x, y, vx, vy, w


@kernel
def advance_range(discs, walls, contacts, wall_law, cand, touch, touch_list, dt, alpha, box, lo, hi):
    """Add the wall contacts of discs ``lo .. hi`` to their pair forces and advance them.

    Only the candidate walls ``cand[p]`` (bit ``w``) of each disc are tested
    (``walls.wall_contact``, parameters ``wall_law``); bit ``w`` of ``touch[p]`` records a contact.
    ``box = [x_lo, x_hi, y_lo, y_hi]`` bounds the centres inside the moved walls.

    Returns the largest squared displacement since ``pos_ref``, the first disc with a non-finite
    state, the first disc whose centre left the box (``n`` when none) and the number of discs
    touching a wall, listed in order in ``touch_list[lo ..]``.
    """
    pos, vel, omega, radius, inv_mass, inv_inertia, pos_ref, force, torque = discs
    wall_pos, wall_vel, wall_axis, wall_side = walls[0], walls[1], walls[2], walls[3]
    wall_fs, wall_fn, wall_ft = contacts[6], contacts[7], contacts[8]
    x_lo, x_hi, y_lo, y_hi = box[0], box[1], box[2], box[3]
    n = pos.shape[0]
    d2_max = 0.0
    bad = n
    esc = n
    n_touch = 0
    for pp in range(lo, hi):
        p = np.uint64(pp)  # unsigned: see contact_law.pair_forces
        r = radius[p]
        fx = force[p, 0]
        fy = force[p, 1]
        m = torque[p]
        mask = cand[p]
        if mask:
            now = 0
            for w in range(4):
                if not mask & (1 << w):
                    continue
                touching, wx, wy, t_force, spring, n_force = wall_contact(pos, vel, omega, r, p, w, wall_pos,
                                                                          wall_vel, wall_axis, wall_side,
                                                                          wall_fs[p, w], wall_law, dt)
                wall_fs[p, w] = spring
                wall_fn[p, w] = n_force
                wall_ft[p, w] = t_force
                if touching:
                    fx += wx
                    fy += wy
                    m += r * t_force
                    now |= 1 << w
            touch[p] = now
            if now:
                touch_list[lo + n_touch] = pp
                n_touch += 1
            force[p, 0] = fx
            force[p, 1] = fy
            torque[p] = m
        x, y, vx, vy, w_p = advance_disc(pos, vel, omega, inv_mass, inv_inertia, p, fx, fy, m, alpha, dt)
        # one test for five values: a NaN or infinity in any makes the sum non-finite (so does a
        # sum of finite values that overflows: that state has blown up too); the flags of
        # core.jit keep the compiler from folding it
        if bad == n and not math.isfinite(x + y + vx + vy + w_p):
            bad = pp
        ddx = x - pos_ref[p, 0]
        ddy = y - pos_ref[p, 1]
        d2 = ddx * ddx + ddy * ddy
        if d2 > d2_max:
            d2_max = d2
        if esc == n and (x < x_lo or x > x_hi or y < y_lo or y > y_hi):
            esc = pp
    return d2_max, bad, esc, n_touch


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
