"""The step kernel: many leap-frog steps of discs between walls in one compiled call.

:func:`run_steps` is the one driver of every way dem-lab steps a simulation (``Simulation.run``
on the calling thread or on Numba threads, the batched kernel of ``core.batch``). Per step
(seed section 3.1; ``integrator`` gives the update, ``contact_law`` the pair contact,
``walls`` the disc-wall contact):

1. rebuild the Verlet list when a disc has moved more than ``skin / 2`` since the last build
   (``neighbours.rebuild_verlet``), and cut it into ``n_ranges`` disc ranges
   (``parallel.partition``); the list holds the pairs within ``capillary_range + skin`` of
   touching, so that it holds every pair within the capillary range until the next build
   (``contact_law``: a bridge acts across a gap below ``capillary_range``);
2. refresh the discs that may touch a wall (centres within ``2 skin`` of it at the last build,
   or touching it now; ``walls.wall_candidates``) at every rebuild and whenever a wall has moved
   more than ``skin / 2`` since: as discs move at most ``skin / 2`` between builds, no other disc
   can touch a wall, so this equals testing every disc against every wall;
3. pair forces, wall contacts and the leap-frog update: on one range the pair loop
   (``contact_law.pair_forces``) then ``integrator.advance_range`` over all discs; on several,
   one parallel pass (``parallel.step_ranges``);
4. the wall sums in disc order (``walls.wall_sums``), their running mean over the call, and the
   tests: a non-finite state, a centre outside the moved walls.

Arguments are four tuples of arrays and scalars, each field named once in ``state``:
``discs`` (``state.DISC_FIELDS``), ``walls`` (``state.WALL_FIELDS``), ``contacts``
(``state.CONTACT_FIELDS``, the ``ContactTable``) and ``params = (pair_law, wall_law, dt, alpha,
skin)`` with ``pair_law = (kn, ks, etan, etas, mu, p_s, capillary_range)`` and ``wall_law = (kn,
ks, etan, etas, mu_w)`` (slab values in SI, ``Material.contact_params``; ``mu_w`` per wall). Plain tuples, not
named ones: Numba types a plain tuple in C at each call and a named tuple in Python, which
costs far more per call (docs/benchmarks.md, "Current figures").

The kernel never raises: it reports through ``info = [steps_done, status, detail, rebuilds]``
with ``status`` one of the ``STATUS_*`` codes, so that Python can grow the contact table, or
raise an error naming the step and disc. Results are bit-identical on any ``n_ranges`` (module
docstring of ``parallel``).
"""

from __future__ import annotations

import numpy as np

from .contact_law import pair_forces
from .integrator import advance_range
from .jit import kernel
from .neighbours import rebuild_verlet
from .parallel import cut, new_plan, new_snapshot, snapshot, step_ranges
from .walls import wall_candidates, wall_sums, wall_touch_bits

STATUS_OK = 0
STATUS_OVERFLOW = 1   # detail = number of pairs the Verlet list needs
STATUS_NONFINITE = 2  # detail = index of the first disc with a non-finite state
STATUS_ESCAPED = 3    # detail = index of the first disc whose centre left the walls


@kernel
def rebuild(discs, contacts, skin, n_pairs, info):
    """``neighbours.rebuild_verlet`` (list distance ``skin``) with the kernel's bookkeeping: a rebuild is counted in
    ``info[3]``; an overflow sets ``info[1:3] = [STATUS_OVERFLOW, needed]``. Returns the count
    (negative on overflow)."""
    pos, radius, pos_ref = discs[0], discs[3], discs[6]
    pair_i, pair_j, pair_fs, pair_fn, pair_ft = contacts[0], contacts[1], contacts[2], contacts[3], contacts[4]
    count = rebuild_verlet(pos, radius, skin, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs, pos_ref)
    if count < 0:
        info[1] = STATUS_OVERFLOW
        info[2] = -count
    else:
        info[3] += 1
    return count


@kernel
def stop(info, n_pairs_io, n_pairs, steps_done, status, detail):
    """Record an early end: ``info[:3] = [steps_done, status, detail]`` and the pair count held."""
    info[0] = steps_done
    info[1] = status
    info[2] = detail
    n_pairs_io[0] = n_pairs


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


@kernel
def run_steps(discs, walls, contacts, params, n_steps, force_rebuild, info, n_ranges):
    """Advance ``n_steps`` leap-frog steps on ``n_ranges`` disc ranges (module docstring); the
    arrays change in place.

    After return, ``force``/``torque`` hold the undamped contact forces of the last step,
    ``wall_load`` etc. the last step's wall sums, ``wall_load_mean`` the wall loads averaged over
    the steps of this call (the servo reads it: one step's load on a wall with few contacts is
    noisy), and ``info = [steps_done, status, detail, rebuilds]``. On a non-finite state the other
    discs of that step are still advanced; the reported step and disc are the first.
    """
    pos, radius, pos_ref = discs[0], discs[3], discs[6]
    wall_pos, wall_axis, wall_side = walls[0], walls[2], walls[3]
    wall_load, wall_shear, wall_contacts, wall_load_mean = walls[4], walls[5], walls[6], walls[7]
    pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs_io, wall_fs, wall_fn, wall_ft = contacts
    pair_law, wall_law, dt, alpha, skin = params
    n = pos.shape[0]
    n_pairs = n_pairs_io[0]
    half_skin2 = 0.25 * skin * skin
    # discs move less than skin / 2 between builds, so a pair farther than this at a build cannot
    # come within the capillary range (gap < pair_law[6]) before the next one
    list_skin = skin + pair_law[6]
    touch = wall_touch_bits(wall_fs, wall_fn, wall_ft)
    near = (np.zeros(n, dtype=np.int64), touch, np.zeros(n, dtype=np.int64))  # (cand, touch, touch_list)
    wall_ref = wall_pos.copy()
    blk = (np.zeros(n_ranges), np.zeros(n_ranges, dtype=np.int64), np.zeros(n_ranges, dtype=np.int64),
           np.zeros(n_ranges, dtype=np.int64))  # per range: (largest d2, non-finite disc, escaped disc, touching)
    plan = new_plan(n, pair_i.shape[0], n_ranges)
    n_halo = cut(plan, pair_i, pair_j, n_pairs, n)
    old = new_snapshot(discs, contacts, n_ranges)
    wall_new = np.empty(4)
    box = np.empty(4)
    load_sum = np.zeros(4)
    need_rebuild = force_rebuild
    need_cand = True
    info[:] = 0
    for step in range(n_steps):
        if need_rebuild:
            count = rebuild(discs, contacts, list_skin, n_pairs, info)
            if count < 0:
                n_pairs_io[0] = n_pairs
                return
            n_pairs = count
            need_rebuild = False
            need_cand = True
            n_halo = cut(plan, pair_i, pair_j, n_pairs, n)
        if need_cand:
            wall_candidates(pos_ref, radius, wall_pos, wall_axis, wall_side, 2.0 * skin, touch, near[0])
            wall_ref[:] = wall_pos
            need_cand = False
        moved_box(walls, dt, wall_new, box)
        if n_ranges == 1:
            # the pass of parallel.step_range on one range, without its bookkeeping (slices, empty
            # border loops), which costs a fixed share of a step of a small specimen
            discs[7][:, :] = 0.0
            discs[8][:] = 0.0
            pair_forces(discs[0], discs[1], discs[2], radius, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs,
                        pair_law, dt, discs[7], discs[8])
            blk[0][0], blk[1][0], blk[2][0], blk[3][0] = advance_range(discs, walls, contacts, wall_law, near[0],
                                                                       touch, near[2], dt, alpha, box, 0, n)
        else:
            snapshot(discs, contacts, old, plan, n_halo)
            step_ranges(discs, walls, contacts, old, plan, near, params, box, blk)
        wall_sums(wall_fn, wall_ft, touch, near[2], plan[0], blk[3], wall_load, wall_shear, wall_contacts)
        for w in range(4):
            load_sum[w] += wall_load[w]
            wall_load_mean[w] = load_sum[w] / (step + 1)
        bad = blk[1].min()
        if bad < n:
            stop(info, n_pairs_io, n_pairs, step + 1, STATUS_NONFINITE, bad)
            return
        wall_pos[:] = wall_new
        esc = blk[2].min()
        if esc < n:
            stop(info, n_pairs_io, n_pairs, step + 1, STATUS_ESCAPED, esc)
            return
        if blk[0].max() > half_skin2:
            need_rebuild = True
        for w in range(4):
            if abs(wall_pos[w] - wall_ref[w]) > 0.5 * skin:
                need_cand = True
        info[0] = step + 1
    n_pairs_io[0] = n_pairs
    if need_rebuild:
        # leave a valid list behind so measurements after the call see every contact
        count = rebuild(discs, contacts, list_skin, n_pairs, info)
        if count >= 0:
            n_pairs_io[0] = count
