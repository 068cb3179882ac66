"""Four rigid, frictional, axis-aligned walls (platens) bounding the biaxial specimen.

``wall_pos = [x_left, x_right, y_bottom, y_top]`` (m) and ``wall_vel`` (m/s, along each
wall's own normal axis) are prescribed by the caller; the stress servo that sets them lives
in ``dem_lab.cell.servo``. Each wall is an infinite line; the specimen is the rectangle they
bound. Walls use the particle-platen parameters of Table I and carry no adhesion (``P_s``
acts between particles only, seed section 3.1).

Wall ``w`` touches a disc along axis ``WALL_AXIS[w]``; ``WALL_SIDE[w]`` is +1 where the wall
lies below the disc on that axis (left, bottom) and -1 where above (right, top).

The step kernel (``stepping.run_steps``) sees the walls as one tuple, the *boundary* of the
cell: ``walls = (wall_pos, wall_vel, wall_axis, wall_side, wall_load, wall_shear,
wall_contacts, wall_load_mean)`` (``state.WALL_FIELDS``). Everything the kernel knows about
walls goes through this module: :func:`wall_contact` (inlined, the one disc-wall contact every
kernel computes), the candidate discs near a wall (:func:`wall_candidates`) and the wall sums
(:func:`wall_sums`). Another kind of boundary (a periodic cell, whose pairs take the minimum
image instead) is a sibling of this module with the same three roles.
"""

from __future__ import annotations

import numpy as np

from .contact_law import normal_force, tangential_force
from .jit import kernel

LEFT, RIGHT, BOTTOM, TOP = 0, 1, 2, 3
WALL_NAMES = ("left", "right", "bottom", "top")
WALL_AXIS = np.array([0, 0, 1, 1], dtype=np.int64)
WALL_SIDE = np.array([1.0, -1.0, 1.0, -1.0])


@kernel(inline="always")
def wall_overlap(x_axis, r, wall_coord, side):
    """Overlap (m) of a disc of radius ``r`` at axis coordinate ``x_axis`` with a wall."""
    return r - side * (x_axis - wall_coord)


@kernel(inline="always")
def wall_contact(pos, vel, omega, r, p, w, wall_pos, wall_vel, wall_axis, wall_side, spring_old, law, dt):
    """Contact of disc ``p`` (radius ``r``) with wall ``w``, a body of infinite mass (seed section 3.1: platen
    spring-dashpot with Coulomb slip, no ``P_s``).

    ``law = (kn, ks, etan, etas, mu)`` are the particle-platen slab parameters with ``mu`` an
    array of the four walls' friction coefficients (lateral walls may differ from the platens,
    ``Material.phi_lateral_deg``). Returns ``(touching, fx, fy, T, spring, N)`` as
    ``contact_law.pair_contact`` does for the disc (the unit normal points from the disc towards
    the wall); all zero when the disc does not touch.
    """
    kn, ks, etan, etas, mu = law
    ax = wall_axis[w]
    side = wall_side[w]
    overlap = wall_overlap(pos[p, ax], r, wall_pos[w], side)
    if overlap <= 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    nx = -side if ax == 0 else 0.0
    ny = -side if ax == 1 else 0.0
    dvx = (wall_vel[w] if ax == 0 else 0.0) - vel[p, 0]
    dvy = (wall_vel[w] if ax == 1 else 0.0) - vel[p, 1]
    v_n = dvx * nx + dvy * ny
    v_t = -dvx * ny + dvy * nx - omega[p] * r
    n_force = normal_force(overlap, -v_n, kn, etan)
    t_force, spring, _ = tangential_force(spring_old, v_t, ks, etas, mu[w] * n_force, dt)
    return True, -n_force * nx - t_force * ny, -n_force * ny + t_force * nx, t_force, spring, n_force


@kernel
def wall_touch_bits(wall_fs, wall_fn, wall_ft):
    """Bit ``w`` of entry ``p``: disc ``p`` holds a disc-wall history with wall ``w`` (so the kernel
    visits it and clears the history once the contact opens)."""
    n = wall_fs.shape[0]
    touch = np.empty(n, dtype=np.int64)
    for p in range(n):
        bits = 0
        for w in range(4):  # no branch: a third faster than testing each value
            held = (wall_fs[p, w] != 0.0) | (wall_fn[p, w] != 0.0) | (wall_ft[p, w] != 0.0)
            bits |= np.int64(held) << w
        touch[p] = bits
    return touch


@kernel
def wall_candidates(pos_ref, radius, wall_pos, wall_axis, wall_side, reach, touch, cand):
    """Bit ``w`` of ``cand[p]``: disc ``p`` at ``pos_ref`` is within ``reach`` (m) of wall ``w``, or it
    touched the wall at the last step (bit ``w`` of ``touch[p]``)."""
    cand[:] = touch
    for w in range(4):
        ax = wall_axis[w]
        side = wall_side[w]
        at = wall_pos[w]
        bit = 1 << w
        for p in range(pos_ref.shape[0]):
            if -wall_overlap(pos_ref[p, ax], radius[p], at, side) < reach:
                cand[p] |= bit


@kernel
def wall_sums(wall_fn, wall_ft, touch, touch_list, list_lo, list_len, wall_load, wall_shear, wall_contacts):
    """``wall_load[w]``, ``wall_shear[w]``, ``wall_contacts[w]``: the sums of the normal and tangential
    forces and the count of the touching disc-wall pairs, over the discs listed in
    ``touch_list[list_lo[t] .. list_lo[t] + list_len[t]]`` for each ``t`` (bit ``w`` of ``touch``
    marks a contact with wall ``w``), in that order: disc order when the lists are."""
    wall_load[:] = 0.0
    wall_shear[:] = 0.0
    wall_contacts[:] = 0
    for t in range(list_len.shape[0]):
        for q in range(list_lo[t], list_lo[t] + list_len[t]):
            p = touch_list[q]
            for w in range(4):
                if touch[p] & (1 << w):
                    wall_load[w] += wall_fn[p, w]
                    wall_shear[w] += wall_ft[p, w]
                    wall_contacts[w] += 1


def check_walls(wall_pos) -> None:
    """Raise ``ValueError`` if walls are not finite or cross (left >= right, bottom >= top)."""
    w = np.asarray(wall_pos, dtype=float)
    if w.shape != (4,) or not np.all(np.isfinite(w)):
        raise ValueError(f"wall_pos = {w!r}: need 4 finite values [x_left, x_right, y_bottom, y_top] (m)")
    if w[LEFT] >= w[RIGHT]:
        raise ValueError(f"walls cross: x_left = {float(w[LEFT])!r} m >= x_right = {float(w[RIGHT])!r} m")
    if w[BOTTOM] >= w[TOP]:
        raise ValueError(f"walls cross: y_bottom = {float(w[BOTTOM])!r} m >= y_top = {float(w[TOP])!r} m")
