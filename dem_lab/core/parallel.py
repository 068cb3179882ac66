"""Multi-threaded leap-frog kernel (``prange``) with race-free force accumulation.

:func:`run_steps_parallel` has the signature of the serial reference
:func:`~dem_lab.core.integrator.run_steps` and the same physics (seed section 3.1, Eq. 5, 7-8;
see ``integrator`` and ``contact_law``). On ``T`` threads each step makes two parallel passes:

1. **pairs**: the ``(i, j)``-sorted Verlet list is cut into ``T`` equal blocks; thread ``t``
   zeroes the span of discs its block reaches (:func:`block_spans`) in its own force and torque
   buffer (block 0: ``force``/``torque`` themselves) and runs the serial
   :func:`~dem_lab.core.integrator.pair_forces` on its block into it. Each pair belongs to
   one block, so its tangential spring ``pair_fs[k]`` (owned by the pair) is updated exactly
   once per step, and no two threads write the same buffer;
2. **discs**: disc ``p`` sums the buffer entries of the blocks that reach it in thread order,
   adds its own disc-wall contacts (history owned by the disc) and is integrated; block results (largest
   displacement, first non-finite or escaped disc) are a maximum and minimum indices.

Disc-wall contacts are evaluated only for candidates: discs whose centre at the last Verlet
build (``pos_ref``) lay within ``2 skin`` of the wall, refreshed at every rebuild and whenever a
wall has moved more than ``skin / 2`` since; as discs move at most ``skin / 2`` between builds,
no other disc can touch a wall, so this equals evaluating every disc-wall pair. The wall sums
(``wall_load`` ...) are added serially in disc order over the discs touching a wall.

Results: on one thread the force sums are formed in the serial kernel's order, so the result
is bit-identical to ``run_steps``; on ``T > 1`` threads a disc's pair forces are summed per block
and the ``T`` partial sums added, which differs from the serial order by round-off only. A
given thread count gives bit-identical results run to run (static blocks, fixed order). The
Verlet rebuild is the serial one (``integrator._rebuild``).

:func:`run_steps_serial` is the same kernel on one block and no thread pool: the kernel of
``Simulation(threads=None)`` and of the batched kernel. It does the serial reference's work
in the reference's order, minus the wall tests of discs far from every wall, with the escape
test folded into the update loop: bit-identical to ``run_steps`` and faster.

Thread counts are set with :func:`threads`, a context manager over ``numba.set_num_threads``.
The kernel synchronises its threads twice per step, so it needs free cores: with other busy
processes on the machine (and Linux's per-session CPU shares, ``sched_autogroup``) the extra
threads get no extra CPU and every barrier waits for a descheduled thread; it then runs far
slower than on one thread (docs/benchmarks.md). Use it on otherwise idle cores.
"""

from __future__ import annotations

import contextlib
import math

import numba
import numpy as np
from numba import prange

from .contact_law import normal_force, tangential_force
from .integrator import STATUS_ESCAPED, STATUS_NONFINITE, STATUS_OK, _rebuild, _stop, pair_forces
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


@kernel(parallel=True)
def pair_pass(pos, vel, omega, radius, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs,
              kn, ks, etan, etas, mu, p_s, dt, force, torque, fbuf, tbuf, span):
    """Pair forces (seed Eq. 5, 7-8) of block ``t`` of the pair list, in parallel
    (:func:`~dem_lab.core.integrator.pair_forces` on each): block 0 into ``force``/``torque``
    themselves, block ``t > 0`` into ``fbuf[t]``, ``tbuf[t]``; only discs ``span[t, 0] ..
    span[t, 1]`` are touched, so only they are zeroed."""
    n_blocks = fbuf.shape[0]
    for t in prange(n_blocks):
        lo = t * n_pairs // n_blocks
        hi = (t + 1) * n_pairs // n_blocks
        a, b = span[t, 0], span[t, 1]
        if t == 0:
            f, m = force, torque
        else:
            f, m = fbuf[t], tbuf[t]
        f[a:b, :] = 0.0
        m[a:b] = 0.0
        pair_forces(pos, vel, omega, radius, pair_i[lo:hi], pair_j[lo:hi], pair_fs[lo:hi], pair_fn[lo:hi],
                    pair_ft[lo:hi], hi - lo, kn, ks, etan, etas, mu, p_s, dt, f, m)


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
def disc_range(pos, vel, omega, radius, inv_mass, inv_inertia, wall_pos, wall_vel, wall_axis, wall_side, cand,
               fbuf, tbuf, span, wall_fs, wall_fn, wall_ft, touch, touch_list, pos_ref, kn, ks, etan, etas, mu, dt,
               alpha, x_lo, x_hi, y_lo, y_hi, force, torque, lo, hi):
    """Sum the pair-force buffers of discs ``lo .. hi`` in buffer order, add their wall contacts
    and integrate them (module docstring). ``fbuf``/``tbuf`` may be ``force``/``torque`` themselves.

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
    for p in range(lo, hi):
        r = radius[p]
        if fbuf.shape[0] == 1:
            fx = fbuf[0, p, 0]
            fy = fbuf[0, p, 1]
            m = tbuf[0, p]
        else:  # in buffer order (block 0 is force/torque); a buffer whose span misses p holds
            # nothing for it (adding 0 is exact)
            fx = 0.0
            fy = 0.0
            m = 0.0
            if span[0, 0] <= p < span[0, 1]:
                fx = force[p, 0]
                fy = force[p, 1]
                m = torque[p]
            for t in range(1, fbuf.shape[0]):
                if span[t, 0] <= p < span[t, 1]:
                    fx += fbuf[t, p, 0]
                    fy += fbuf[t, p, 1]
                    m += tbuf[t, p]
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
                touch_list[lo + n_touch] = p
                n_touch += 1
        force[p, 0] = fx
        force[p, 1] = fy
        torque[p] = m
        if alpha > 0.0 and vel[p, 0] != 0.0:
            fx -= alpha * abs(fx) * math.copysign(1.0, vel[p, 0])
        if alpha > 0.0 and vel[p, 1] != 0.0:
            fy -= alpha * abs(fy) * math.copysign(1.0, vel[p, 1])
        if alpha > 0.0 and omega[p] != 0.0:
            m -= alpha * abs(m) * math.copysign(1.0, omega[p])
        vel[p, 0] += fx * inv_mass[p] * dt
        vel[p, 1] += fy * inv_mass[p] * dt
        omega[p] += m * inv_inertia[p] * dt
        x = pos[p, 0] + vel[p, 0] * dt
        y = pos[p, 1] + vel[p, 1] * dt
        pos[p, 0] = x
        pos[p, 1] = y
        # one test for five values: a NaN or infinity in any makes the sum non-finite (so does a
        # sum of finite values that overflows: that state has blown up too); the flags of
        # core.jit keep the compiler from folding it
        if bad == n and not math.isfinite(x + y + vel[p, 0] + vel[p, 1] + omega[p]):
            bad = p
        ddx = x - pos_ref[p, 0]
        ddy = y - pos_ref[p, 1]
        d2 = ddx * ddx + ddy * ddy
        if d2 > d2_max:
            d2_max = d2
        if esc == n and (x < x_lo or x > x_hi or y < y_lo or y > y_hi):
            esc = p
    return d2_max, bad, esc, n_touch


@kernel(parallel=True)
def disc_pass(pos, vel, omega, radius, inv_mass, inv_inertia, wall_pos, wall_vel, wall_axis, wall_side, cand,
              fbuf, tbuf, span, wall_fs, wall_fn, wall_ft, touch, touch_list, pos_ref, kn, ks, etan, etas, mu, dt,
              alpha, x_lo, x_hi, y_lo, y_hi, force, torque, blk_d2, blk_bad, blk_esc, blk_touch):
    """:func:`disc_range` over ``len(blk_d2)`` blocks of discs in parallel; block ``b``'s results go
    to ``blk_d2[b]``, ``blk_bad[b]``, ``blk_esc[b]``, ``blk_touch[b]``."""
    n = pos.shape[0]
    n_blocks = blk_d2.shape[0]
    for b in prange(n_blocks):
        blk_d2[b], blk_bad[b], blk_esc[b], blk_touch[b] = disc_range(
            pos, vel, omega, radius, inv_mass, inv_inertia, wall_pos, wall_vel, wall_axis, wall_side, cand,
            fbuf, tbuf, span, wall_fs, wall_fn, wall_ft, touch, touch_list, pos_ref, kn, ks, etan, etas, mu, dt,
            alpha, x_lo, x_hi, y_lo, y_hi, force, torque, b * n // n_blocks, (b + 1) * n // n_blocks)


@kernel
def block_spans(pair_i, pair_j, n_pairs, n_discs, span):
    """``span[t] = [first, last + 1]`` of the discs that block ``t`` of the ``(i, j)``-sorted pair
    list touches (blocks as in :func:`pair_pass`); ``[0, n_discs]`` for a single block. With the
    spatial numbering of the specimens, each block touches little more than its share."""
    n_blocks = span.shape[0]
    if n_blocks == 1:
        span[0, 0] = 0
        span[0, 1] = n_discs
        return
    for t in range(n_blocks):
        lo = t * n_pairs // n_blocks
        hi = (t + 1) * n_pairs // n_blocks
        if hi <= lo:
            span[t, 0] = 0
            span[t, 1] = 0
            continue
        top = 0
        for k in range(lo, hi):
            top = max(top, pair_j[k])
        span[t, 0] = pair_i[lo]
        span[t, 1] = top + 1


@kernel
def wall_sums(wall_fn, wall_ft, touch, touch_list, blk_touch, wall_load, wall_shear, wall_contacts):
    """``wall_load[w]``, ``wall_shear[w]``, ``wall_contacts[w]`` over the touching disc-wall pairs
    listed by :func:`disc_range`, in disc order (the serial kernel's summation order)."""
    n = touch.shape[0]
    n_blocks = blk_touch.shape[0]
    wall_load[:] = 0.0
    wall_shear[:] = 0.0
    wall_contacts[:] = 0
    for b in range(n_blocks):
        lo = b * n // n_blocks
        for q in range(lo, lo + blk_touch[b]):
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
    :func:`~dem_lab.core.integrator.run_steps`. On a non-finite state the other discs of that
    step are still advanced (the serial kernel stops at the failing disc); the reported step and
    disc are the same.
    """
    _run_steps_parallel(*args, numba.get_num_threads())


@kernel
def _run_steps_parallel(pos, vel, omega, radius, inv_mass, inv_inertia, wall_pos, wall_vel,
                        wall_axis, wall_side, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs_io,
                        wall_fs, wall_fn, wall_ft, pos_ref,
                        kn, ks, etan, etas, mu, kn_w, ks_w, etan_w, etas_w, mu_w, p_s,
                        dt, alpha, skin, n_steps, force_rebuild,
                        force, torque, wall_load, wall_shear, wall_contacts, wall_load_mean, info, n_blocks):
    """:func:`run_steps_parallel` with the pair list and the discs cut into ``n_blocks`` blocks
    (one per thread)."""
    n = pos.shape[0]
    n_pairs = n_pairs_io[0]
    half_skin2 = 0.25 * skin * skin
    if n_blocks == 1:  # the serial order: pair forces straight into force/torque
        fbuf = force.reshape(1, n, 2)
        tbuf = torque.reshape(1, n)
    else:
        fbuf = np.empty((n_blocks, n, 2))
        tbuf = np.empty((n_blocks, n))
    touch = np.zeros(n, dtype=np.int64)  # discs with a disc-wall history, so that it is cleared
    for p in range(n):
        for w in range(4):
            if wall_fs[p, w] != 0.0 or wall_fn[p, w] != 0.0 or wall_ft[p, w] != 0.0:
                touch[p] |= 1 << w
    cand = np.zeros(n, dtype=np.int64)
    wall_ref = wall_pos.copy()
    touch_list = np.zeros(n, dtype=np.int64)
    blk_d2 = np.zeros(n_blocks)
    blk_bad = np.zeros(n_blocks, dtype=np.int64)
    blk_esc = np.zeros(n_blocks, dtype=np.int64)
    blk_touch = np.zeros(n_blocks, dtype=np.int64)
    span = np.zeros((n_blocks, 2), dtype=np.int64)
    block_spans(pair_i, pair_j, n_pairs, n, span)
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
            block_spans(pair_i, pair_j, n_pairs, n, span)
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
        if n_blocks == 1:  # no thread pool round trip on one thread
            force[:, :] = 0.0
            torque[:] = 0.0
            pair_forces(pos, vel, omega, radius, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs,
                        kn, ks, etan, etas, mu, p_s, dt, force, torque)
            blk_d2[0], blk_bad[0], blk_esc[0], blk_touch[0] = disc_range(
                pos, vel, omega, radius, inv_mass, inv_inertia, wall_pos, wall_vel, wall_axis, wall_side, cand,
                fbuf, tbuf, span, wall_fs, wall_fn, wall_ft, touch, touch_list, pos_ref, kn_w, ks_w, etan_w, etas_w,
                mu_w, dt, alpha, box[0], box[1], box[2], box[3], force, torque, 0, n)
        else:
            pair_pass(pos, vel, omega, radius, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs,
                      kn, ks, etan, etas, mu, p_s, dt, force, torque, fbuf, tbuf, span)
            disc_pass(pos, vel, omega, radius, inv_mass, inv_inertia, wall_pos, wall_vel, wall_axis, wall_side, cand,
                      fbuf, tbuf, span, wall_fs, wall_fn, wall_ft, touch, touch_list, pos_ref, kn_w, ks_w, etan_w,
                      etas_w, mu_w, dt, alpha, box[0], box[1], box[2], box[3], force, torque, blk_d2, blk_bad, blk_esc,
                      blk_touch)
        wall_sums(wall_fn, wall_ft, touch, touch_list, blk_touch, wall_load, wall_shear, wall_contacts)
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
