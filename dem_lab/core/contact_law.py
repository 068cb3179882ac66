"""Linear spring-dashpot contact with Coulomb slip and capillary adhesion.

Seed section 3.1 (spring and dashpot in normal and tangential directions, no tension in the
normal spring, Coulomb slip), Eq. 5 (adhesive force ``P_s`` along the line of centres, no
moment) and Eq. 7-8 (Coulomb limit on ``f_n = N + P_s``, i.e. cohesion ``c_s = P_s tan phi``).

Sign conventions (documented once, used by every kernel):

* ``n`` is the unit normal from body i to body j, ``t = (-n_y, n_x)``.
* overlap ``delta = r_i + r_j - |x_j - x_i|`` (> 0 in contact).
* relative tangential velocity at the contact point
  ``v_t = (v_j - v_i) . t - (omega_i r_i + omega_j r_j)`` (DESIGN.md section 3; the other sign
  injects energy).
* the force on i is ``F_i = -(N - P_s) n + T t`` and ``F_j = -F_i``; the torque on i is
  ``r_i T`` and on j is ``r_j T`` (Eq. 5: ``P_s`` adds no moment).

Adhesion acts only while the discs overlap (``delta > 0``); a contact that opens loses its
capillary force and its tangential history. The paper leaves rupture open; this is our
choice (no rupture distance), documented in docs/physics.md.
"""

from __future__ import annotations

import math

from .jit import kernel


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
