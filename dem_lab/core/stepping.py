"""The step kernel: many leap-frog steps of discs in one compiled call, between walls or in a periodic cell.

:func:`run_steps` is the one driver of every way dem-lab steps a simulation (``Simulation.run``
on the calling thread or on Numba threads, the batched kernel of ``core.batch``). Its boundary is
one tuple, the walls (``walls``) or the periodic cell (``periodic``); what differs between the two
goes through the roles of ``boundary``, which Numba resolves when it compiles the kernel for the
tuple's type. Per step (seed section 3.1; ``integrator`` gives the update, ``contact_law`` the pair
contact):

1. rebuild the Verlet list when a disc has moved more than the boundary allows since the last
   build (``skin / 2``; in a periodic cell less the deformation since, ``periodic``), and cut it
   into ``n_ranges`` disc ranges (``parallel.partition``); the list holds the pairs within
   ``capillary_range + skin`` of touching, so that it holds every pair within the capillary range
   until the next build (``contact_law``: a bridge acts across a gap below ``capillary_range``);
2. what the boundary needs before the pass (``boundary.before_pass``): between walls the discs
   that may touch a wall (``walls.before_pass``) and the walls' next positions; in a periodic
   cell the pair frame of the step (shape, minimum image, the cell's next shape);
3. pair forces and the disc pass: on one range the pair loop (``contact_law.pair_forces``) then
   the disc pass over all discs (``boundary.advance``: wall contacts and the leap-frog update, or
   the homogeneous deformation and the update); on several, one parallel pass
   (``parallel.step_ranges``);
4. after the pass (``boundary.after_pass``): the wall sums in disc order and their running mean
   over the call, the walls' or the cell's new position; then the tests: a non-finite state, a
   centre outside the moved walls.

Arguments are four tuples of arrays and scalars, each field named once in ``state``:
``discs`` (``state.DISC_FIELDS``), ``walls`` (the boundary: ``state.WALL_FIELDS`` or
``state.CELL_FIELDS``), ``contacts`` (``state.CONTACT_FIELDS``, the ``ContactTable``) and
``params = (pair_law, wall_law, dt, alpha, skin)`` with the laws ``contact_law.PairLaw`` and
``walls.WallLaw`` (``Material.pair_law``, ``Material.wall_law``; a periodic cell ignores the wall law).
From Python the laws come as plain tuples, ``tuple(law)``, which the kernel names again: Numba types a
plain tuple in C at each call and a named tuple in Python, which costs far more per call
(docs/benchmarks.md, "Current figures"). The loop itself is :func:`step_loop`, which the batched
kernel calls with the laws named.

The kernel never raises: it reports through ``info = [steps_done, status, detail, rebuilds]``
with ``status`` one of the ``STATUS_*`` codes (``core.status``), so that Python can grow the
contact table, or raise an error naming the step and disc. Results are bit-identical on any
``n_ranges`` (module docstring of ``parallel``).
"""

from __future__ import annotations

import numpy as np

from .boundary import advance, after_pass, before_pass, pair_frame, rebuild_pairs, start_call
from .contact_law import PairLaw, pair_forces
from .jit import kernel
from .parallel import cut, new_plan, new_snapshot, snapshot, step_ranges
from .status import STATUS_CELL_TOO_SMALL, STATUS_ESCAPED, STATUS_NONFINITE, STATUS_OK, STATUS_OVERFLOW
from .walls import WallLaw

__all__ = ["STATUS_CELL_TOO_SMALL", "STATUS_ESCAPED", "STATUS_NONFINITE", "STATUS_OK", "STATUS_OVERFLOW",
           "run_steps", "step_loop"]


@kernel
def rebuild(discs, walls, contacts, skin, n_pairs, info):
    """``boundary.rebuild_pairs`` with the kernel's bookkeeping: a rebuild is counted in ``info[3]``; a
    failure sets ``info[1:3] = [status, detail]`` (an overflow's detail: the pairs needed). Returns the
    count (negative on failure)."""
    count, status = rebuild_pairs(walls, discs, contacts, skin, n_pairs)
    if status != STATUS_OK:
        info[1] = status
        info[2] = count
        return -1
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
def run_steps(discs, walls, contacts, params, n_steps, force_rebuild, info, n_ranges):
    """:func:`step_loop` called from Python: the laws of ``params`` come as plain tuples and are named
    here (module docstring), so that the serial and the batched kernel share one compiled loop."""
    pair_values, wall_values, dt, alpha, skin = params
    step_loop(discs, walls, contacts, (PairLaw(*pair_values), WallLaw(*wall_values), dt, alpha, skin), n_steps,
              force_rebuild, info, n_ranges)


@kernel
def step_loop(discs, walls, contacts, params, n_steps, force_rebuild, info, n_ranges):
    """Advance ``n_steps`` leap-frog steps on ``n_ranges`` disc ranges (module docstring); the
    arrays change in place.

    After return, ``force``/``torque`` hold the undamped contact forces of the last step,
    ``wall_load`` etc. the last step's wall sums, ``wall_load_mean`` the wall loads averaged over
    the steps of this call (the servo reads it: one step's load on a wall with few contacts is
    noisy), and ``info = [steps_done, status, detail, rebuilds]``. On a non-finite state the other
    discs of that step are still advanced; the reported step and disc are the first.
    """
    pos = discs[0]
    pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs_io = (contacts[0], contacts[1], contacts[2], contacts[3],
                                                              contacts[4], contacts[5])
    pair_law, wall_law, dt, alpha, skin = params
    n = pos.shape[0]
    n_pairs = n_pairs_io[0]
    # discs move less than skin / 2 between builds, so a pair farther than this at a build cannot
    # come within the capillary range (a gap below it) before the next one
    list_skin = skin + pair_law.capillary_range
    side = start_call(walls, discs, contacts, list_skin, dt)
    frame = pair_frame(walls, side)
    blk = (np.zeros(n_ranges), np.zeros(n_ranges, dtype=np.int64), np.zeros(n_ranges, dtype=np.int64),
           np.zeros(n_ranges, dtype=np.int64))  # per range: (largest d2, non-finite disc, escaped disc, touching)
    plan = new_plan(n, pair_i.shape[0], n_ranges)
    n_halo = cut(plan, pair_i, pair_j, n_pairs, n)
    old = new_snapshot(discs, contacts, n_ranges)
    need_rebuild = force_rebuild
    info[:] = 0
    for step in range(n_steps):
        rebuilt = need_rebuild
        if need_rebuild:
            count = rebuild(discs, walls, contacts, list_skin, n_pairs, info)
            if count < 0:
                n_pairs_io[0] = n_pairs
                return
            n_pairs = count
            need_rebuild = False
            n_halo = cut(plan, pair_i, pair_j, n_pairs, n)
        before_pass(walls, side, discs, skin, dt, rebuilt)
        if n_ranges == 1:
            # the pass of parallel.step_range on one range, without its bookkeeping (slices, empty
            # border loops), which costs a fixed share of a step of a small specimen
            discs[7][:, :] = 0.0
            discs[8][:] = 0.0
            pair_forces(discs[0], discs[1], discs[2], discs[3], pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs,
                        pair_law, dt, discs[7], discs[8], frame)
            blk[0][0], blk[1][0], blk[2][0], blk[3][0] = advance(walls, side, discs, contacts, wall_law, dt, alpha,
                                                                 0, n)
        else:
            snapshot(discs, contacts, old, plan, n_halo)
            step_ranges(discs, walls, contacts, old, plan, side, pair_law, wall_law, dt, alpha, blk)
        esc, limit = after_pass(walls, side, discs, contacts, plan, blk, step, skin)
        bad = blk[1].min()
        if bad < n:
            stop(info, n_pairs_io, n_pairs, step + 1, STATUS_NONFINITE, bad)
            return
        if esc < n:
            stop(info, n_pairs_io, n_pairs, step + 1, STATUS_ESCAPED, esc)
            return
        if blk[0].max() > limit:
            need_rebuild = True
        info[0] = step + 1
    n_pairs_io[0] = n_pairs
    if need_rebuild:
        # leave a valid list behind so measurements after the call see every contact
        count = rebuild(discs, walls, contacts, list_skin, n_pairs, info)
        if count >= 0:
            n_pairs_io[0] = count
