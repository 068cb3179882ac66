"""Multi-threaded leap-frog kernel (``prange``): one parallel pass per step, no shared writes.

:func:`run_steps_parallel` has the signature of the serial reference
:func:`~dem_lab.core.integrator.run_steps` and the same physics (seed section 3.1, Eq. 5, 7-8;
see ``integrator`` and ``contact_law``). On ``T`` threads the discs are cut into ``T`` ranges of
consecutive indices (:func:`partition`, at every Verlet rebuild; with the spatial numbering of
the specimens a range is a band of the specimen) and thread ``t`` owns range ``t``: it alone
writes the force, torque, wall contacts and new state of its discs, and the history of the
pairs whose first disc ``i`` it owns. Each step is one parallel pass; thread ``t``

1. zeroes the force and torque of its discs;
2. evaluates its *incoming* pairs (first disc in an earlier range, second disc its own) and adds
   their reaction to its discs only: a pair across two ranges is evaluated by both owners
   (through the one :func:`~dem_lab.core.integrator.pair_contact`, so with the same bits), which
   costs the few pairs along the range borders instead of a second pass over the discs;
3. evaluates its own pairs (the ``(i, j)``-sorted list's pairs with ``i`` in its range), storing
   their history, normal and tangential force, and adds each to ``i`` and, when it owns it, ``j``;
4. adds the wall contacts of its discs (history owned by the disc) and integrates them.

A thread reads the discs and pair histories of other ranges only for the pairs across a
border, and then from a snapshot of them (``old_*``: the ~100 discs of those pairs and their
histories, copied before each pass): what a thread reads is never written in the same pass.
The wall sums (``wall_load`` ...) are added serially in disc order after the pass.

Results: every disc's forces are summed in the serial kernel's order (its incoming pairs come
before its own pairs in the sorted list), so results on any thread count are bit-identical to
the serial kernel and to ``run_steps``; and to each other run to run. The Verlet rebuild is the
serial one (``integrator._rebuild``).

Disc-wall contacts are evaluated only for candidates: discs whose centre at the last Verlet
build (``pos_ref``) lay within ``2 skin`` of the wall, refreshed at every rebuild and whenever a
wall has moved more than ``skin / 2`` since; as discs move at most ``skin / 2`` between builds,
no other disc can touch a wall, so this equals evaluating every disc-wall pair.

:func:`run_steps_serial` is the same kernel on one range (its pair and disc loops called directly,
no snapshot), in place and with no thread pool: the
kernel of ``Simulation(threads=None)`` and of the batched kernel. It does the serial
reference's work in the reference's order, minus the wall tests of discs far from every wall,
with the escape test folded into the update loop: bit-identical to ``run_steps`` and faster.

Thread counts are set with :func:`threads`, a context manager over ``numba.set_num_threads``.
The kernel synchronises its threads once per step, so it needs free cores: with other busy
processes on the machine (and Linux's per-session CPU shares, ``sched_autogroup``) the extra
threads get no extra CPU and every step waits for a descheduled thread; it then runs far
slower than on one thread (docs/benchmarks.md). Use it on otherwise idle cores.
"""

from __future__ import annotations

import contextlib
import math

import numba
import numpy as np
from numba import prange

from .contact_law import normal_force, tangential_force
from .integrator import STATUS_ESCAPED, STATUS_NONFINITE, STATUS_OK, _rebuild, _stop, pair_contact, pair_forces
from .jit import kernel
from .walls import wall_overlap


@contextlib.contextmanager
def threads(n: int | None):
    """Run the enclosed block with ``n`` Numba threads and restore the previous count on exit.

    ``n = None`` leaves the count as it is. ``n`` must lie in ``1 .. numba.config.NUMBA_NUM_THREADS``
    (the pool size, by default the number of CPUs).
    """
    if n is None:
        yield
        return
    n = check_threads(n)
    prev = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        yield
    finally:
        numba.set_num_threads(prev)


def check_threads(n) -> int:
    """Validate a thread count; return it as ``int``."""
    limit = numba.config.NUMBA_NUM_THREADS
    if isinstance(n, bool) or int(n) != n or not 1 <= int(n) <= limit:
        raise ValueError(f"threads = {n!r}: need an integer in 1 .. {limit} (NUMBA_NUM_THREADS)")
    return int(n)


# cost of integrating a disc in units of one pair evaluation, for balancing the ranges
DISC_COST = 1.0


@kernel
def partition(pair_i, pair_j, n_pairs, n_discs, disc_lo, pair_lo, pair_cut, inc_start, inc_idx, halo):
    """Cut discs ``0 .. n_discs`` into ``T = len(disc_lo) - 1`` ranges ``disc_lo[t] .. disc_lo[t + 1]``
    of near-equal work (pairs with their first disc in the range plus ``DISC_COST`` per disc);
    ``pair_lo[t] .. pair_lo[t + 1]`` are the pairs of the ``(i, j)``-sorted list whose ``i`` lies in
    range ``t``, ``pair_cut[t]`` the first of them whose ``j`` lies beyond the range (``pair_lo[t + 1]``
    when none), and ``inc_idx[inc_start[t] .. inc_start[t + 1]]`` the pairs with ``j`` in range ``t``
    and ``i`` in an earlier one, in list order (so ``inc_idx[:inc_start[-1]]`` lists every pair
    across ranges). Returns the number of discs of those pairs, listed in ``halo``."""
    n_blocks = disc_lo.shape[0] - 1
    if n_blocks == 1:  # the serial kernel: one range, nothing across
        disc_lo[0], disc_lo[1] = 0, n_discs
        pair_lo[0], pair_lo[1] = 0, n_pairs
        pair_cut[0] = n_pairs
        inc_start[:] = 0
        return 0
    firsts = pair_i[:n_pairs]
    total = n_pairs + DISC_COST * n_discs
    disc_lo[0] = 0
    for t in range(1, n_blocks):  # the first p whose work before it reaches t / T of the total
        lo, hi = disc_lo[t - 1], n_discs
        while lo < hi:
            mid = (lo + hi) // 2
            if np.searchsorted(firsts, mid) + DISC_COST * mid < total * t / n_blocks:
                lo = mid + 1
            else:
                hi = mid
        disc_lo[t] = lo
    disc_lo[n_blocks] = n_discs
    pair_lo[:] = np.searchsorted(firsts, disc_lo)
    m = 0  # the pairs across ranges, in list order (few: one pass, then sorted by range)
    for t in range(n_blocks):
        end = disc_lo[t + 1]
        pair_cut[t] = pair_lo[t + 1]
        for k in range(pair_lo[t], pair_lo[t + 1]):
            if pair_j[k] >= end:
                pair_cut[t] = min(pair_cut[t], k)
                inc_idx[m] = k
                m += 1
    cross = inc_idx[:m].copy()
    dest = np.searchsorted(disc_lo, pair_j[cross], side="right") - 1
    inc_start[:] = 0
    for q in range(m):
        inc_start[dest[q] + 1] += 1
    for t in range(n_blocks):
        inc_start[t + 1] += inc_start[t]
    fill = inc_start[:-1].copy()
    for q in range(m):  # stable: list order within each range
        inc_idx[fill[dest[q]]] = cross[q]
        fill[dest[q]] += 1
    discs = np.unique(np.concatenate((pair_i[cross], pair_j[cross])))
    n_halo = discs.shape[0]
    halo[:n_halo] = discs
    return n_halo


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
def disc_range(pos, vel, omega, radius, inv_mass, inv_inertia, wall_pos, wall_vel,
               wall_axis, wall_side, cand, wall_fs, wall_fn, wall_ft, touch, touch_list, pos_ref, kn, ks, etan, etas,
               mu, dt, alpha, x_lo, x_hi, y_lo, y_hi, force, torque, lo, hi):
    """Add the wall contacts of discs ``lo .. hi`` to their pair forces ``force``/``torque`` and
    integrate them.

    Wall contacts of the candidate walls ``cand[p]`` as :func:`~dem_lab.core.integrator.wall_forces`
    (seed section 3.1: platen spring-dashpot with Coulomb slip, ``mu`` per wall, no ``P_s``; bit
    ``w`` of ``touch[p]`` records overlap > 0). The leap-frog update ``v += dt F / m``,
    ``x += dt v`` (and ``omega`` with the torque), with Cundall damping ``alpha``, is the serial one.

    Returns the largest squared displacement since ``pos_ref``, the first disc with a non-finite
    state, the first disc whose centre left the box ``x_lo <= x <= x_hi, y_lo <= y <= y_hi`` of
    the moved walls (``n`` when none) and the number of discs touching a wall, listed in order
    in ``touch_list[lo ..]``.
    """
    n = pos.shape[0]
    d2_max = 0.0
    bad = n
    esc = n
    n_touch = 0
    for pp in range(lo, hi):
        p = np.uint64(pp)  # unsigned: see range_pair_forces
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
                ax = wall_axis[w]
                side = wall_side[w]
                overlap = wall_overlap(pos[p, ax], r, wall_pos[w], side)
                if overlap <= 0.0:
                    wall_fs[p, w] = 0.0
                    wall_fn[p, w] = 0.0
                    wall_ft[p, w] = 0.0
                    continue
                nx = -side if ax == 0 else 0.0
                ny = -side if ax == 1 else 0.0
                dvx = (wall_vel[w] if ax == 0 else 0.0) - vel[p, 0]
                dvy = (wall_vel[w] if ax == 1 else 0.0) - vel[p, 1]
                v_n = dvx * nx + dvy * ny
                v_t = -dvx * ny + dvy * nx - omega[p] * r
                n_force = normal_force(overlap, -v_n, kn, etan)
                t_force, spring, _ = tangential_force(wall_fs[p, w], v_t, ks, etas, mu[w] * n_force, dt)
                wall_fs[p, w] = spring
                wall_fn[p, w] = n_force
                wall_ft[p, w] = t_force
                fx += -n_force * nx - t_force * ny
                fy += -n_force * ny + t_force * nx
                m += r * t_force
                now |= 1 << w
            touch[p] = now
            if now:
                touch_list[lo + n_touch] = pp
                n_touch += 1
            force[p, 0] = fx
            force[p, 1] = fy
            torque[p] = m
        vx = vel[p, 0]
        vy = vel[p, 1]
        w_p = omega[p]
        if alpha > 0.0 and vx != 0.0:
            fx -= alpha * abs(fx) * math.copysign(1.0, vx)
        if alpha > 0.0 and vy != 0.0:
            fy -= alpha * abs(fy) * math.copysign(1.0, vy)
        if alpha > 0.0 and w_p != 0.0:
            m -= alpha * abs(m) * math.copysign(1.0, w_p)
        vx += fx * inv_mass[p] * dt
        vy += fy * inv_mass[p] * dt
        w_p += m * inv_inertia[p] * dt
        x = pos[p, 0] + vx * dt
        y = pos[p, 1] + vy * dt
        vel[p, 0] = vx
        vel[p, 1] = vy
        omega[p] = w_p
        pos[p, 0] = x
        pos[p, 1] = y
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


@kernel
def range_pair_forces(pos, vel, omega, pair_fs, old_pos, old_vel, old_omega, old_fs, radius, pair_i, pair_j,
                      pair_fn, pair_ft, lo, cut, hi, top, inc_idx, inc_lo, inc_hi, kn, ks, etan, etas, mu, p_s, dt,
                      force, torque):
    """Pair forces (seed Eq. 5, 7-8) on the discs of a range ending at disc ``top``: the reactions
    of its incoming pairs ``inc_idx[inc_lo .. inc_hi]`` on their second disc, then its own pairs
    ``lo .. hi`` on both discs (the second only below ``top``), updating their history
    ``pair_fs`` and storing their ``N``, ``T`` in ``pair_fn``, ``pair_ft``. Pairs across ranges
    are evaluated from the snapshot ``old_*`` (module docstring); the pairs ``lo .. cut`` all lie
    inside the range and go through the serial ``pair_forces``."""
    # unsigned indices throughout (see integrator.pair_forces): a loop that does not start at a
    # literal 0 leaves its signed index unproven non-negative
    for q in range(inc_lo, inc_hi):
        k = np.uint64(inc_idx[np.uint64(q)])
        i = np.uint64(pair_i[k])
        j = np.uint64(pair_j[k])
        touching, fx, fy, t_force, _, _ = pair_contact(old_pos, old_vel, old_omega, radius, i, j, old_fs[k],
                                                       kn, ks, etan, etas, mu, p_s, dt)
        if touching:
            force[j, 0] -= fx
            force[j, 1] -= fy
            torque[j] += radius[j] * t_force
    pair_forces(pos, vel, omega, radius, pair_i[lo:cut], pair_j[lo:cut], pair_fs[lo:cut], pair_fn[lo:cut],
                pair_ft[lo:cut], cut - lo, kn, ks, etan, etas, mu, p_s, dt, force, torque)
    utop = np.uint64(top)
    # the range's last pairs, some reaching beyond it: pair_forces' loop body plus the choice of
    # arrays, kept apart from pair_forces so that the serial loop carries no such branch (5-8 %)
    for kk in range(cut, hi):
        k = np.uint64(kk)
        i = np.uint64(pair_i[k])
        j = np.uint64(pair_j[k])
        inside = j < utop
        # one inlined call on the chosen arrays (two calls, one per branch, ran 4x slower)
        at_pos = pos if inside else old_pos
        at_vel = vel if inside else old_vel
        at_omega = omega if inside else old_omega
        spring_old = pair_fs[k] if inside else old_fs[k]
        touching, fx, fy, t_force, spring, n_force = pair_contact(at_pos, at_vel, at_omega, radius, i, j, spring_old,
                                                                 kn, ks, etan, etas, mu, p_s, dt)
        pair_fs[k] = spring
        pair_fn[k] = n_force
        pair_ft[k] = t_force
        if touching:
            force[i, 0] += fx
            force[i, 1] += fy
            torque[i] += radius[i] * t_force
            if inside:
                force[j, 0] -= fx
                force[j, 1] -= fy
                torque[j] += radius[j] * t_force


@kernel
def snapshot(pos, vel, omega, pair_fs, old_pos, old_vel, old_omega, old_fs, halo, n_halo, cross, n_cross):
    """Copy the state of the discs ``halo[:n_halo]`` and the history of the pairs ``cross[:n_cross]``
    (those across ranges) into ``old_*``, which the threads read while they update the live arrays."""
    for q in range(n_halo):
        p = halo[q]
        old_pos[p, 0] = pos[p, 0]
        old_pos[p, 1] = pos[p, 1]
        old_vel[p, 0] = vel[p, 0]
        old_vel[p, 1] = vel[p, 1]
        old_omega[p] = omega[p]
    for q in range(n_cross):
        old_fs[cross[q]] = pair_fs[cross[q]]


@kernel
def step_range(t, pos, vel, omega, pair_fs, old_pos, old_vel, old_omega, old_fs, radius, inv_mass, inv_inertia,
               wall_pos, wall_vel, wall_axis, wall_side, cand, pair_i, pair_j, pair_fn, pair_ft, disc_lo, pair_lo,
               pair_cut, inc_start, inc_idx, wall_fs, wall_fn, wall_ft, touch, touch_list, pos_ref, kn, ks, etan, etas,
               mu, p_s, kn_w, ks_w, etan_w, etas_w, mu_w, dt, alpha, x_lo, x_hi, y_lo, y_hi, force, torque,
               blk_d2, blk_bad, blk_esc, blk_touch):
    """One step of disc range ``t`` (module docstring): zero its forces, add its pair forces
    (:func:`range_pair_forces`), then its wall contacts and integrate it (:func:`disc_range`,
    results into ``blk_*[t]``). The serial kernel does the same on its one range, without the
    range bookkeeping (``_run_steps_parallel``)."""
    a = disc_lo[t]
    b = disc_lo[t + 1]
    force[a:b, :] = 0.0
    torque[a:b] = 0.0
    range_pair_forces(pos, vel, omega, pair_fs, old_pos, old_vel, old_omega, old_fs, radius, pair_i, pair_j,
                      pair_fn, pair_ft, pair_lo[t], pair_cut[t], pair_lo[t + 1], b, inc_idx, inc_start[t],
                      inc_start[t + 1], kn, ks, etan, etas, mu, p_s, dt, force, torque)
    blk_d2[t], blk_bad[t], blk_esc[t], blk_touch[t] = disc_range(
        pos, vel, omega, radius, inv_mass, inv_inertia, wall_pos, wall_vel, wall_axis, wall_side, cand,
        wall_fs, wall_fn, wall_ft, touch, touch_list, pos_ref, kn_w, ks_w, etan_w, etas_w, mu_w, dt, alpha,
        x_lo, x_hi, y_lo, y_hi, force, torque, a, b)


@kernel(parallel=True)
def step_ranges(pos, vel, omega, pair_fs, old_pos, old_vel, old_omega, old_fs, radius, inv_mass, inv_inertia,
                wall_pos, wall_vel, wall_axis, wall_side, cand, pair_i, pair_j, pair_fn, pair_ft, disc_lo, pair_lo,
                pair_cut, inc_start, inc_idx, wall_fs, wall_fn, wall_ft, touch, touch_list, pos_ref, kn, ks, etan, etas,
                mu, p_s, kn_w, ks_w, etan_w, etas_w, mu_w, dt, alpha, x_lo, x_hi, y_lo, y_hi, force, torque,
                blk_d2, blk_bad, blk_esc, blk_touch):
    """:func:`step_range` of every disc range in parallel, range ``t`` on its own thread."""
    for t in prange(disc_lo.shape[0] - 1):
        step_range(t, pos, vel, omega, pair_fs, old_pos, old_vel, old_omega, old_fs, radius, inv_mass, inv_inertia,
                   wall_pos, wall_vel, wall_axis, wall_side, cand, pair_i, pair_j, pair_fn, pair_ft, disc_lo, pair_lo,
                   pair_cut, inc_start, inc_idx, wall_fs, wall_fn, wall_ft, touch, touch_list, pos_ref, kn, ks, etan,
                   etas, mu, p_s, kn_w, ks_w, etan_w, etas_w, mu_w, dt, alpha, x_lo, x_hi, y_lo, y_hi, force, torque,
                   blk_d2, blk_bad, blk_esc, blk_touch)


@kernel
def wall_sums(wall_fn, wall_ft, touch, touch_list, disc_lo, blk_touch, wall_load, wall_shear, wall_contacts):
    """``wall_load[w]``, ``wall_shear[w]``, ``wall_contacts[w]`` over the touching disc-wall pairs
    listed by :func:`disc_range` for each range, in disc order (the serial kernel's summation order)."""
    wall_load[:] = 0.0
    wall_shear[:] = 0.0
    wall_contacts[:] = 0
    for t in range(blk_touch.shape[0]):
        for q in range(disc_lo[t], disc_lo[t] + blk_touch[t]):
            p = touch_list[q]
            for w in range(4):
                if touch[p] & (1 << w):
                    wall_load[w] += wall_fn[p, w]
                    wall_shear[w] += wall_ft[p, w]
                    wall_contacts[w] += 1


def run_steps_serial(*args):
    """Advance ``n_steps`` leap-frog steps on the calling thread (module docstring); arguments,
    outputs and ``info`` as :func:`~dem_lab.core.integrator.run_steps`, results bit-identical."""
    _run_steps_parallel(*args, 1)


def run_steps_parallel(*args):
    """Advance ``n_steps`` leap-frog steps on the current Numba threads (module docstring).

    Arguments, outputs and ``info = [steps_done, status, detail, rebuilds]`` as
    :func:`~dem_lab.core.integrator.run_steps`, results bit-identical to it. On a non-finite
    state the other discs of that step are still advanced (the serial kernel stops at the failing
    disc); the reported step and disc are the same.
    """
    _run_steps_parallel(*args, numba.get_num_threads())


@kernel
def _run_steps_parallel(pos, vel, omega, radius, inv_mass, inv_inertia, wall_pos, wall_vel,
                        wall_axis, wall_side, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs_io,
                        wall_fs, wall_fn, wall_ft, pos_ref,
                        kn, ks, etan, etas, mu, kn_w, ks_w, etan_w, etas_w, mu_w, p_s,
                        dt, alpha, skin, n_steps, force_rebuild,
                        force, torque, wall_load, wall_shear, wall_contacts, wall_load_mean, info, n_blocks):
    """:func:`run_steps_parallel` with the discs cut into ``n_blocks`` ranges (one per thread)."""
    n = pos.shape[0]
    n_pairs = n_pairs_io[0]
    half_skin2 = 0.25 * skin * skin
    touch = np.empty(n, dtype=np.int64)  # discs with a disc-wall history, so that it is cleared
    for p in range(n):
        bits = 0
        for w in range(4):  # no branch: 21 us instead of 31-37 us per call on the paper specimen
            held = (wall_fs[p, w] != 0.0) | (wall_fn[p, w] != 0.0) | (wall_ft[p, w] != 0.0)
            bits |= np.int64(held) << w
        touch[p] = bits
    cand = np.zeros(n, dtype=np.int64)
    wall_ref = wall_pos.copy()
    touch_list = np.zeros(n, dtype=np.int64)
    blk_d2 = np.zeros(n_blocks)
    blk_bad = np.zeros(n_blocks, dtype=np.int64)
    blk_esc = np.zeros(n_blocks, dtype=np.int64)
    blk_touch = np.zeros(n_blocks, dtype=np.int64)
    disc_lo = np.zeros(n_blocks + 1, dtype=np.int64)
    pair_lo = np.zeros(n_blocks + 1, dtype=np.int64)
    pair_cut = np.zeros(n_blocks, dtype=np.int64)
    inc_start = np.zeros(n_blocks + 1, dtype=np.int64)
    inc_idx = np.empty(pair_i.shape[0] if n_blocks > 1 else 0, dtype=np.int64)
    halo = np.empty(n if n_blocks > 1 else 0, dtype=np.int64)
    n_halo = partition(pair_i, pair_j, n_pairs, n, disc_lo, pair_lo, pair_cut, inc_start, inc_idx, halo)
    if n_blocks > 1:  # the snapshot of the state across ranges (only its halo entries are used)
        old_pos, old_vel, old_omega, old_fs = np.empty_like(pos), np.empty_like(vel), np.empty_like(omega), \
            np.empty_like(pair_fs)
    else:  # nothing is read across ranges
        old_pos, old_vel, old_omega, old_fs = pos, vel, omega, pair_fs
    wall_new = np.empty(4)
    box = np.empty(4)  # [x_lo, x_hi, y_lo, y_hi] of the moved walls
    load_sum = np.zeros(4)
    need_rebuild = force_rebuild
    need_cand = True
    info[0] = 0
    info[1] = STATUS_OK
    info[2] = 0
    info[3] = 0
    for step in range(n_steps):
        if need_rebuild:
            count = _rebuild(pos, radius, skin, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs, pos_ref, info)
            if count < 0:
                n_pairs_io[0] = n_pairs
                return
            n_pairs = count
            need_rebuild = False
            need_cand = True
            n_halo = partition(pair_i, pair_j, n_pairs, n, disc_lo, pair_lo, pair_cut, inc_start, inc_idx, halo)
        if need_cand:
            wall_candidates(pos_ref, radius, wall_pos, wall_axis, wall_side, 2.0 * skin, touch, cand)
            wall_ref[:] = wall_pos
            need_cand = False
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
        if n_blocks == 1:
            # step_range(0, ...) without the range bookkeeping (slices, empty border loops): that
            # costs a fixed ~0.6 us a step, 12 % of a step of the envs' 150-disc specimens
            force[:, :] = 0.0
            torque[:] = 0.0
            pair_forces(pos, vel, omega, radius, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs,
                        kn, ks, etan, etas, mu, p_s, dt, force, torque)
            blk_d2[0], blk_bad[0], blk_esc[0], blk_touch[0] = disc_range(
                pos, vel, omega, radius, inv_mass, inv_inertia, wall_pos, wall_vel, wall_axis, wall_side, cand,
                wall_fs, wall_fn, wall_ft, touch, touch_list, pos_ref, kn_w, ks_w, etan_w, etas_w, mu_w, dt, alpha,
                box[0], box[1], box[2], box[3], force, torque, 0, n)
        else:
            snapshot(pos, vel, omega, pair_fs, old_pos, old_vel, old_omega, old_fs, halo, n_halo, inc_idx,
                     inc_start[n_blocks])
            step_ranges(pos, vel, omega, pair_fs, old_pos, old_vel, old_omega, old_fs, radius, inv_mass, inv_inertia,
                        wall_pos, wall_vel, wall_axis, wall_side, cand, pair_i, pair_j, pair_fn, pair_ft, disc_lo,
                        pair_lo, pair_cut, inc_start, inc_idx, wall_fs, wall_fn, wall_ft, touch, touch_list, pos_ref,
                        kn, ks, etan, etas, mu, p_s, kn_w, ks_w, etan_w, etas_w, mu_w, dt, alpha,
                        box[0], box[1], box[2], box[3], force, torque, blk_d2, blk_bad, blk_esc, blk_touch)
        wall_sums(wall_fn, wall_ft, touch, touch_list, disc_lo, blk_touch, wall_load, wall_shear, wall_contacts)
        for w in range(4):
            load_sum[w] += wall_load[w]
            wall_load_mean[w] = load_sum[w] / (step + 1)
        bad = n
        esc = n
        max_d2 = 0.0
        for b in range(n_blocks):
            bad = min(bad, blk_bad[b])
            esc = min(esc, blk_esc[b])
            max_d2 = max(max_d2, blk_d2[b])
        if bad < n:
            _stop(info, n_pairs_io, n_pairs, step + 1, STATUS_NONFINITE, bad)
            return
        wall_pos[:] = wall_new
        if esc < n:
            _stop(info, n_pairs_io, n_pairs, step + 1, STATUS_ESCAPED, esc)
            return
        if max_d2 > half_skin2:
            need_rebuild = True
        for w in range(4):
            if abs(wall_pos[w] - wall_ref[w]) > 0.5 * skin:
                need_cand = True
        info[0] = step + 1
    n_pairs_io[0] = n_pairs
    if need_rebuild:
        # leave a valid list behind so measurements after the call see every contact
        count = _rebuild(pos, radius, skin, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs, pos_ref, info)
        if count >= 0:
            n_pairs_io[0] = count
