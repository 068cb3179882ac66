"""Overlap removal for specimen generation: a frictionless, massless relaxation kernel.

Used by the specimen generation protocol (``dem_lab.specimen``): random disc centres in a fixed
box are pushed apart until the largest overlap is below a tolerance. Each iteration moves every
disc by half of each of its pair overlaps (and the full wall overlap) along the line of
centres (a Jacobi projection), capped at ``max_move``. At a solid fraction below jamming the
iteration reaches an overlap-free, force-free ("not yet loaded") random assembly. In a periodic
cell (``cell`` given: its shape ``h``) the pairs take the minimum image (``periodic``) and there
are no walls.
"""

from __future__ import annotations

import math

import numpy as np

from . import periodic
from .jit import kernel
from .neighbours import build_pairs


@kernel
def relax_overlaps(pos, radius, box, tol, max_iter, skin, cell=None):
    """Push discs apart in place until ``max overlap / r_min < tol``; return ``(iters, max_rel)``.

    ``box = [x_left, x_right, y_bottom, y_top]`` (m); ``skin`` (m) is the Verlet skin used for
    the pair list, rebuilt whenever the accumulated move could exceed ``skin / 2``. With ``cell``
    (a periodic cell's shape ``h``, m) the box is ignored: pairs by minimum image, no walls.
    """
    n = pos.shape[0]
    r_min = radius.min()
    max_move = 0.05 * skin
    rebuild_every = 10
    cap = 8 * n
    pi = np.empty(cap, dtype=np.int64)
    pj = np.empty(cap, dtype=np.int64)
    npairs = 0
    disp = np.zeros((n, 2))
    worst = 0.0
    frame = np.zeros(periodic.FRAME_SIZE)
    if cell is not None:
        periodic.set_shape(frame, cell)
    for it in range(max_iter):
        if it % rebuild_every == 0:
            while True:
                if cell is None:
                    npairs = build_pairs(pos, radius, skin, box[0], box[2], box[1], box[3], pi, pj)
                else:
                    npairs = periodic.build_pairs(pos, radius, skin, cell, pi, pj)
                if 0 <= npairs <= cap:
                    break
                if npairs < 0:  # the cell is too small for a pair list
                    return max_iter, np.inf
                cap = 2 * npairs
                pi = np.empty(cap, dtype=np.int64)
                pj = np.empty(cap, dtype=np.int64)
        disp[:, :] = 0.0
        worst = 0.0
        for k in range(npairs):
            i = pi[k]
            j = pj[k]
            dx = pos[j, 0] - pos[i, 0]
            dy = pos[j, 1] - pos[i, 1]
            if cell is not None:
                dx, dy = periodic.minimum_image(frame, dx, dy)
            d = math.sqrt(dx * dx + dy * dy)
            ov = radius[i] + radius[j] - d
            if ov <= 0.0:
                continue
            if ov > worst:
                worst = ov
            if d == 0.0:
                dx, dy, d = 1.0, 0.0, 1.0
            ux = dx / d
            uy = dy / d
            # heavier push on the smaller disc keeps large discs from drifting
            wi = radius[j] ** 2 / (radius[i] ** 2 + radius[j] ** 2)
            wj = 1.0 - wi
            disp[i, 0] -= wi * ov * ux
            disp[i, 1] -= wi * ov * uy
            disp[j, 0] += wj * ov * ux
            disp[j, 1] += wj * ov * uy
        for i in range(n if cell is None else 0):
            lo = box[0] + radius[i] - pos[i, 0]
            if lo > 0.0:
                disp[i, 0] += lo
                worst = max(worst, lo)
            hi = pos[i, 0] + radius[i] - box[1]
            if hi > 0.0:
                disp[i, 0] -= hi
                worst = max(worst, hi)
            lo = box[2] + radius[i] - pos[i, 1]
            if lo > 0.0:
                disp[i, 1] += lo
                worst = max(worst, lo)
            hi = pos[i, 1] + radius[i] - box[3]
            if hi > 0.0:
                disp[i, 1] -= hi
                worst = max(worst, hi)
        if worst / r_min < tol:
            return it, worst / r_min
        for i in range(n):
            mx = disp[i, 0]
            my = disp[i, 1]
            m = math.sqrt(mx * mx + my * my)
            if m > max_move:
                mx *= max_move / m
                my *= max_move / m
            # over-relaxation factor 1.0: move by the full Jacobi correction
            pos[i, 0] += mx
            pos[i, 1] += my
    return max_iter, worst / r_min
