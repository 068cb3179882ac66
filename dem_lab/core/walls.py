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
(:func:`wall_sums`), called by the kernel through the boundary roles at the end of this module
(:func:`start_call` .. :func:`after_pass`, picked by ``boundary``). The other kind of boundary,
the periodic cell (``periodic``, whose pairs take the minimum image), has the same roles.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .contact_law import normal_force, tangential_force
from .jit import kernel
from .neighbours import rebuild_verlet
from .status import STATUS_OK, STATUS_OVERFLOW

LEFT, RIGHT, BOTTOM, TOP = 0, 1, 2, 3
WALL_NAMES = ("left", "right", "bottom", "top")
WALL_AXIS = np.array([0, 0, 1, 1], dtype=np.int64)
WALL_SIDE = np.array([1.0, -1.0, 1.0, -1.0])


class WallLaw(NamedTuple):
    """The parameters of the particle-platen contact, slab values in SI (``material``), built in one place,
    ``Material.wall_law``; read by name in :func:`wall_contact`. It travels as ``contact_law.PairLaw``
    does (plain from Python, named again in the kernel)."""

    kn: float       #: normal stiffness k'_N t (N/m)
    ks: float       #: tangential stiffness k'_S t (N/m)
    etan: float     #: normal dashpot eta'_N t (N s/m)
    etas: float     #: tangential dashpot eta'_S t (N s/m)
    mu: np.ndarray  #: friction coefficient of each wall ``[left, right, bottom, top]``


@kernel(inline="always")
def wall_law_of(laws, b):
    """Specimen ``b``'s :class:`WallLaw` from a ``WallLaw`` of per-specimen arrays (``core.batch``)."""
    return WallLaw(kn=laws.kn[b], ks=laws.ks[b], etan=laws.etan[b], etas=laws.etas[b], mu=laws.mu[b])


@kernel(inline="always")
def wall_overlap(x_axis, r, wall_coord, side):
    """Overlap (m) of a disc of radius ``r`` at axis coordinate ``x_axis`` with a wall."""
    return r - side * (x_axis - wall_coord)


@kernel(inline="always")
def wall_contact(pos, vel, omega, r, p, w, wall_pos, wall_vel, wall_axis, wall_side, spring_old, law, dt):
    """Contact of disc ``p`` (radius ``r``) with wall ``w``, a body of infinite mass (seed section 3.1: platen
    spring-dashpot with Coulomb slip, no ``P_s``).

    ``law`` is the :class:`WallLaw`, with ``mu`` the four walls' friction coefficients (lateral walls may
    differ from the platens, ``Material.phi_lateral_deg``). Returns ``(touching, fx, fy, T, spring, N)`` as
    ``contact_law.pair_contact`` does for the disc (the unit normal points from the disc towards
    the wall); all zero when the disc does not touch.
    """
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
    n_force = normal_force(overlap, -v_n, law.kn, law.etan)
    t_force, spring, _ = tangential_force(spring_old, v_t, law.ks, law.etas, law.mu[w] * n_force, dt)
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


@kernel
def moved_box(walls, dt, wall_new, box):
    """``wall_new``: the wall positions after this step; ``box = [x_lo, x_hi, y_lo, y_hi]`` the
    rectangle they bound (a centre outside it has escaped)."""
    wall_pos, wall_vel, wall_axis, wall_side = walls[0], walls[1], walls[2], walls[3]
    box[0] = -np.inf
    box[1] = np.inf
    box[2] = -np.inf
    box[3] = np.inf
    for w in range(4):
        wall_new[w] = wall_pos[w] + wall_vel[w] * dt
        b = 2 * wall_axis[w]
        if wall_side[w] > 0.0:
            box[b] = max(box[b], wall_new[w])
        else:
            box[b + 1] = min(box[b + 1], wall_new[w])


# -- the boundary roles of the step kernel (see ``boundary``) ----------------------------------------
@kernel
def start_call(bound, discs, contacts, skin, dt):
    """What a call of the step kernel keeps for the walls: ``(cand, touch, touch_list, wall_ref, wall_new,
    box, load_sum, refresh)``: the candidate walls and the touching walls of each disc (bits), the
    touching discs in order, the wall positions at the last candidate search, those after the step,
    the box they bound, the running sum of the wall loads and a flag asking for a new search."""
    n = discs[0].shape[0]
    touch = wall_touch_bits(contacts[6], contacts[7], contacts[8])
    return (np.zeros(n, dtype=np.int64), touch, np.zeros(n, dtype=np.int64), bound[0].copy(), np.empty(4),
            np.empty(4), np.zeros(4), np.ones(1, dtype=np.int64))


@kernel
def rebuild_pairs(bound, discs, contacts, skin, n_pairs):
    """``neighbours.rebuild_verlet``; returns ``(count, status)``: ``STATUS_OVERFLOW`` with the count
    needed (nothing changed)."""
    count = rebuild_verlet(discs[0], discs[3], skin, contacts[0], contacts[1], contacts[2], contacts[3],
                           contacts[4], n_pairs, discs[6])
    if count < 0:
        return -count, STATUS_OVERFLOW
    return count, STATUS_OK


@kernel
def before_pass(bound, side, discs, skin, dt, rebuilt):
    """Refresh the discs that may touch a wall (centres within ``2 skin`` of it at the last build, or
    touching it now) after a rebuild or once a wall has moved more than ``skin / 2`` since the last
    search (discs move at most ``skin / 2`` between builds, so no other disc can touch a wall), then
    the walls' positions after the step and the box they bound."""
    cand, touch, wall_ref, refresh = side[0], side[1], side[3], side[7]
    if rebuilt or refresh[0]:
        wall_candidates(discs[6], discs[3], bound[0], bound[2], bound[3], 2.0 * skin, touch, cand)
        wall_ref[:] = bound[0]
        refresh[0] = 0
    moved_box(bound, dt, side[4], side[5])


@kernel
def pair_frame(bound, side):
    """Pairs between walls take their plain branch vectors: no frame."""
    return None


@kernel
def after_pass(bound, side, discs, contacts, plan, blk, step, skin):
    """The wall sums in disc order (:func:`wall_sums`) and their running mean over the call; then, unless
    a disc went non-finite, the walls move. Returns ``(escaped, limit)``: the first disc whose centre
    left the box (``n`` when none) and the squared displacement ``(skin / 2)^2`` beyond which the Verlet
    list must be rebuilt."""
    wall_pos, wall_load, wall_shear, wall_contacts, wall_load_mean = bound[0], bound[4], bound[5], bound[6], bound[7]
    touch, touch_list, wall_ref, wall_new, load_sum, refresh = side[1], side[2], side[3], side[4], side[6], side[7]
    wall_sums(contacts[7], contacts[8], touch, touch_list, plan[0], blk[3], wall_load, wall_shear, wall_contacts)
    for w in range(4):
        load_sum[w] += wall_load[w]
        wall_load_mean[w] = load_sum[w] / (step + 1)
    n = discs[0].shape[0]
    if blk[1].min() < n:
        return n, 0.0
    wall_pos[:] = wall_new
    for w in range(4):
        if abs(wall_pos[w] - wall_ref[w]) > 0.5 * skin:
            refresh[0] = 1
    return blk[2].min(), 0.25 * skin * skin


def check_walls(wall_pos) -> None:
    """Raise ``ValueError`` if walls are not finite or cross (left >= right, bottom >= top)."""
    w = np.asarray(wall_pos, dtype=float)
    if w.shape != (4,) or not np.all(np.isfinite(w)):
        raise ValueError(f"wall_pos = {w!r}: need 4 finite values [x_left, x_right, y_bottom, y_top] (m)")
    if w[LEFT] >= w[RIGHT]:
        raise ValueError(f"walls cross: x_left = {float(w[LEFT])!r} m >= x_right = {float(w[RIGHT])!r} m")
    if w[BOTTOM] >= w[TOP]:
        raise ValueError(f"walls cross: y_bottom = {float(w[BOTTOM])!r} m >= y_top = {float(w[TOP])!r} m")
