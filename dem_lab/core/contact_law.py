"""Linear spring-dashpot contact with Coulomb slip and capillary adhesion.

Seed section 3.1 (spring and dashpot in normal and tangential directions, no tension in the
normal spring, Coulomb slip), Eq. 5 (adhesive force ``P_s`` along the line of centres, no
moment) and Eq. 7-8 (Coulomb limit on ``f_n = N + P_s``, i.e. cohesion ``c_s = P_s tan phi``).

Sign conventions (documented once, used by every kernel):

* ``n`` is the unit normal from body i to body j, ``t = (-n_y, n_x)``.
* overlap ``delta = r_i + r_j - |x_j - x_i|`` (> 0 in contact).
* relative tangential velocity at the contact point
  ``v_t = (v_j - v_i) . t - (omega_i r_i + omega_j r_j)`` (docs/physics.md; the other sign
  injects energy, which ``tests/test_conservation.py`` catches).
* the force on i is ``F_i = -(N - P_s) n + T t`` and ``F_j = -F_i``; the torque on i is
  ``r_i T`` and on j is ``r_j T`` (Eq. 5: ``P_s`` adds no moment).

Rupture (the paper leaves it open; docs/physics.md, a model option): with the default
``capillary_range = 0`` adhesion acts only while the discs overlap (``delta > 0``); a contact
that opens loses its capillary force and its tangential history. With ``capillary_range = c > 0``
a capillary bridge also acts across a small gap: while ``0 <= gap < c``
(``gap = |x_j - x_i| - r_i - r_j = -delta``) the pair feels only the adhesive pull ``P_s`` along
the line of centres (no spring, dashpot or tangential force; ``N = 0``; its tangential history is
reset to 0 as for an open pair). Bridges act across small gaps and rupture at a separation of
the order of the cube root of the liquid volume (Lian, Thornton & Adams 1993; Willett et al.
2000); here the bridge forms and ruptures at the same distance ``c`` (no hysteresis) and pulls
with the constant ``P_s`` of Eq. 5 over the whole range.

:func:`pair_contact` is the contact of two discs, inlined into every kernel that evaluates a
pair (:func:`pair_forces` here, the border pairs of ``parallel``), so a pair gives the same bits
in every kernel. Its parameters come as one record, :class:`PairLaw`, built by
``Material.pair_law`` and read by name in every kernel.

In a periodic cell (``periodic``) the pair's branch vector is the minimum image and its relative
velocity adds the homogeneous flow across the branch (``periodic.minimum_image``,
``periodic.flow_velocity``); the kernels say which by the pair ``frame``: ``None`` between walls
(Numba compiles that code out), the cell's frame array in a periodic cell. The contact law is the
same.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .jit import kernel
from .periodic import flow_velocity, minimum_image


class PairLaw(NamedTuple):
    """The parameters of the particle-particle contact, slab values in SI (``material``: Table I values
    times the thickness ``t``). Built in one place, ``Material.pair_law``; a new parameter is a field
    here, its value there, and its use in :func:`pair_contact`.

    Numba passes a named tuple as cheaply as a plain one inside compiled code, and reads a field by
    name at no cost. From Python the kernels take ``tuple(law)`` and name it again,
    ``PairLaw(*values)`` (``stepping.run_steps``): Numba types a plain tuple at a call in C, a named
    one in Python (docs/benchmarks.md, "Current figures").
    """

    kn: float               #: normal stiffness k_N t (N/m)
    ks: float               #: tangential stiffness k_S t (N/m)
    etan: float             #: normal dashpot eta_N t (N s/m)
    etas: float             #: tangential dashpot eta_S t (N s/m)
    mu: float               #: friction coefficient tan(phi_mu)
    p_s: float              #: adhesive force P_s per contact (N), seed Eq. 5
    capillary_range: float  #: gap (m) below which a capillary bridge pulls with P_s (0: the seed's rule)


@kernel(inline="always")
def pair_law_of(laws, b):
    """Specimen ``b``'s :class:`PairLaw` from a ``PairLaw`` of per-specimen arrays (``core.batch``)."""
    return PairLaw(kn=laws.kn[b], ks=laws.ks[b], etan=laws.etan[b], etas=laws.etas[b], mu=laws.mu[b],
                   p_s=laws.p_s[b], capillary_range=laws.capillary_range[b])


@kernel(inline="always")
def normal_force(overlap, overlap_rate, kn, etan):
    """Normal contact force ``N = kn delta + etan d(delta)/dt``, clipped at ``N >= 0``.

    Seed section 3.1: the normal spring has a no-tension constraint; the dashpot acts in
    parallel and the sum is clipped so the contact never pulls (adhesion is added separately).
    """
    f = kn * overlap + etan * overlap_rate
    return f if f > 0.0 else 0.0


@kernel(inline="always")
def tangential_force(spring_old, v_t, ks, etas, limit, dt):
    """Incremental tangential spring + dashpot with Coulomb slip.

    Returns ``(T, spring_new, slipping)``. The spring integrates ``ks v_t dt``; the total
    ``T = spring + etas v_t`` is limited to ``|T| <= limit`` (``limit = tan(phi) (N + P_s)``,
    Eq. 8). On slip the spring is set to the limit and the dashpot carries nothing, so the
    stored history never exceeds the limit.
    """
    spring = spring_old + ks * v_t * dt
    total = spring + etas * v_t
    if abs(total) > limit:
        spring = math.copysign(limit, total)
        return spring, spring, True
    return total, spring, False


@kernel(inline="always")
def bridge_pull(dx, dy, dist2, reach, capillary_range, p_s):
    """A pair that does not overlap (``dist2 >= reach**2``, ``d = (dx, dy)`` from ``i`` to ``j``):
    ``(bridged, fx, fy)``, bridged when its gap is below ``capillary_range`` (module docstring),
    with the pull ``P_s n`` on ``i`` (seed Eq. 5 across the gap); never for ``capillary_range = 0``
    (the seed's rule). The one place of the bridge rule, for the contact law and the measurements."""
    bridge = reach + capillary_range
    if dist2 >= bridge * bridge:
        return False, 0.0, 0.0
    dist = math.sqrt(dist2)
    return True, p_s * (dx / dist), p_s * (dy / dist)


@kernel(inline="always")
def pair_contact(pos, vel, omega, radius, i, j, spring_old, law, dt, frame):
    """Contact of discs ``i`` and ``j`` (unsigned indices) from their state (seed Eq. 5, 7-8) under the
    :class:`PairLaw` ``law``;
    ``frame`` is ``None`` between walls or a periodic cell's frame (module docstring).

    Returns ``(touching, fx, fy, T, spring, N)``: the force ``(fx, fy)`` on ``i`` (``-(fx, fy)``
    on ``j``), the tangential force ``T`` (torque ``r T`` on each disc), the new tangential
    history and the normal force without ``P_s``; all zero for an open pair. A bridged pair
    (gap in ``[0, capillary_range)``, module docstring) is ``touching`` with the force
    ``P_s n`` on ``i`` and ``T``, spring and ``N`` zero. Every kernel computes a pair through this
    one function, so a pair evaluated twice (by the two threads owning its discs, ``parallel``)
    gives the same bits. Signs: module docstring.
    """
    dx = pos[j, 0] - pos[i, 0]
    dy = pos[j, 1] - pos[i, 1]
    if frame is not None:
        dx, dy = minimum_image(frame, dx, dy)
    dist2 = dx * dx + dy * dy
    reach = radius[i] + radius[j]
    if dist2 >= reach * reach:
        bridged, fx, fy = bridge_pull(dx, dy, dist2, reach, law.capillary_range, law.p_s)
        return bridged, fx, fy, 0.0, 0.0, 0.0
    dist = math.sqrt(dist2)
    nx = dx / dist
    ny = dy / dist
    dvx = vel[j, 0] - vel[i, 0]
    dvy = vel[j, 1] - vel[i, 1]
    if frame is not None:
        fvx, fvy = flow_velocity(frame, dx, dy)
        dvx += fvx
        dvy += fvy
    v_n = dvx * nx + dvy * ny
    v_t = -dvx * ny + dvy * nx - (omega[i] * radius[i] + omega[j] * radius[j])
    n_force = normal_force(reach - dist, -v_n, law.kn, law.etan)
    t_force, spring, _ = tangential_force(spring_old, v_t, law.ks, law.etas, law.mu * (n_force + law.p_s), dt)
    net_n = n_force - law.p_s
    return True, -net_n * nx - t_force * ny, -net_n * ny + t_force * nx, t_force, spring, n_force


@kernel
def pair_forces(pos, vel, omega, radius, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs, law, dt, force, torque,
                frame=None):
    """Accumulate the forces of the pairs ``0 .. n_pairs`` (seed Eq. 5, 7-8; :func:`pair_contact`;
    ``frame``: ``None`` between walls, the periodic cell's pair frame otherwise).

    Updates the tangential history ``pair_fs`` and stores the normal force ``N`` (``pair_fn``,
    without ``P_s``) and the tangential force ``T`` (``pair_ft``) of every pair; open pairs get
    zeros.
    """
    for k in range(n_pairs):
        # unsigned: a signed index costs a negative-index fix-up at each of the ~20 array reads
        i = np.uint64(pair_i[k])
        j = np.uint64(pair_j[k])
        touching, fx, fy, t_force, spring, n_force = pair_contact(pos, vel, omega, radius, i, j, pair_fs[k], law, dt,
                                                                  frame)
        pair_fs[k] = spring
        pair_fn[k] = n_force
        pair_ft[k] = t_force
        if touching:
            add_pair(force, torque, radius, i, j, fx, fy, t_force, True)


@kernel(inline="always")
def add_pair(force, torque, radius, i, j, fx, fy, t_force, to_j):
    """Add a pair's force ``(fx, fy)`` and torque ``r T`` to disc ``i`` and, if ``to_j``, the reaction
    to disc ``j`` (:func:`pair_contact`'s signs)."""
    force[i, 0] += fx
    force[i, 1] += fy
    torque[i] += radius[i] * t_force
    if to_j:
        force[j, 0] -= fx
        force[j, 1] -= fy
        torque[j] += radius[j] * t_force
