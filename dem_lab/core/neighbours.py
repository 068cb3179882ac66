"""Neighbour search: a cell list that builds a Verlet list with a skin.

The Verlet list holds every pair ``i < j`` with ``|x_j - x_i| < r_i + r_j + skin``, sorted by
``(i, j)``. It stays valid until some disc has moved more than ``skin / 2`` since the build.
Tangential spring history lives in the list and is carried across rebuilds by a merge on the
sorted pair keys (:func:`match_pairs`, :func:`carry_history`, both in :func:`adopt_pairs`). The periodic
cell builds its list by minimum image (``periodic.build_pairs``) and adopts it the same way.
The list has a fixed capacity; a build that needs more reports the count it needs and leaves the
old list untouched, so Python can grow the arrays and retry (as JAX MD's ``NeighborList`` does).
"""

from __future__ import annotations

import numpy as np

from .jit import kernel


@kernel(inline="always")
def cell_members(cell_of, n_cells):
    """Counting sort of the discs by cell: ``(start, members)``, the discs of cell ``c`` being
    ``members[start[c]:start[c + 1]]`` in disc order (``cell_of[i]``: the cell of disc ``i``)."""
    n = cell_of.shape[0]
    count = np.zeros(n_cells + 1, dtype=np.int64)
    for i in range(n):
        count[cell_of[i] + 1] += 1
    start = np.cumsum(count)
    fill = start[:-1].copy()
    members = np.empty(n, dtype=np.int64)
    for i in range(n):
        members[fill[cell_of[i]]] = i
        fill[cell_of[i]] += 1
    return start, members


@kernel(inline="always")
def append_sorted(buf, nb, i, out_i, out_j, npairs):
    """Sort the ``nb`` neighbours ``buf[:nb]`` of disc ``i`` (insertion sort: a handful) and append the
    pairs ``(i, j)`` to ``out_i, out_j`` as far as they have room; returns the pair count, all pairs
    counted."""
    for a in range(1, nb):
        v = buf[a]
        b = a - 1
        while b >= 0 and buf[b] > v:
            buf[b + 1] = buf[b]
            b -= 1
        buf[b + 1] = v
    cap = out_i.shape[0]
    for a in range(nb):
        if npairs < cap:
            out_i[npairs] = i
            out_j[npairs] = buf[a]
        npairs += 1
    return npairs


@kernel
def build_pairs(pos, radius, skin, lo_x, lo_y, hi_x, hi_y, out_i, out_j):
    """Fill ``out_i, out_j`` with the sorted Verlet pairs; return the number of pairs.

    ``lo/hi`` bound the region holding every disc centre (m). If the number of pairs exceeds
    ``len(out_i)``, the count is still returned (the arrays hold only the first ones).
    """
    n = pos.shape[0]
    r_max = 0.0
    for i in range(n):
        if radius[i] > r_max:
            r_max = radius[i]
    cell = 2.0 * r_max + skin
    nx = max(1, int((hi_x - lo_x) / cell) + 1)
    ny = max(1, int((hi_y - lo_y) / cell) + 1)
    # counting sort of discs into cells
    cell_of = np.empty(n, dtype=np.int64)
    for i in range(n):
        cx = min(max(int((pos[i, 0] - lo_x) / cell), 0), nx - 1)
        cy = min(max(int((pos[i, 1] - lo_y) / cell), 0), ny - 1)
        cell_of[i] = cy * nx + cx
    start, members = cell_members(cell_of, nx * ny)
    buf = np.empty(n, dtype=np.int64)
    npairs = 0
    for i in range(n):
        c = cell_of[i]
        cx = c % nx
        cy = c // nx
        nb = 0
        for dy in range(-1, 2):
            yy = cy + dy
            if yy < 0 or yy >= ny:
                continue
            for dx in range(-1, 2):
                xx = cx + dx
                if xx < 0 or xx >= nx:
                    continue
                cc = yy * nx + xx
                for k in range(start[cc], start[cc + 1]):
                    j = members[k]
                    if j <= i:
                        continue
                    ddx = pos[j, 0] - pos[i, 0]
                    ddy = pos[j, 1] - pos[i, 1]
                    reach = radius[i] + radius[j] + skin
                    if ddx * ddx + ddy * ddy < reach * reach:
                        buf[nb] = j
                        nb += 1
        npairs = append_sorted(buf, nb, i, out_i, out_j, npairs)
    return npairs


@kernel
def match_pairs(old_i, old_j, n_old, new_i, new_j, n_new, n_particles):
    """For each new pair, the index of the same pair in the old sorted list, or -1."""
    idx = np.full(n_new, -1, dtype=np.int64)
    a = 0
    for b in range(n_new):
        key = new_i[b] * n_particles + new_j[b]
        while a < n_old and old_i[a] * n_particles + old_j[a] < key:
            a += 1
        if a < n_old and old_i[a] * n_particles + old_j[a] == key:
            idx[b] = a
    return idx


@kernel
def carry_history(values, idx, count):
    """``values[b] = values[idx[b]]`` for the ``count`` new pairs (0 where ``idx[b] < 0``: a new pair)."""
    carried = np.zeros(count)
    for b in range(count):
        if idx[b] >= 0:
            carried[b] = values[idx[b]]
    values[:count] = carried


@kernel
def rebuild_verlet(pos, radius, skin, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs, pos_ref):
    """Rebuild the Verlet list in place, carrying each surviving pair's tangential history and last
    forces, and reset the displacement reference ``pos_ref`` to ``pos``; return the new count.

    If the capacity is too small nothing changes and ``-needed`` is returned.
    """
    n = pos.shape[0]
    cap = pair_i.shape[0]
    new_i = np.empty(cap, dtype=np.int64)
    new_j = np.empty(cap, dtype=np.int64)
    count = build_pairs(pos, radius, skin, pos[:, 0].min(), pos[:, 1].min(), pos[:, 0].max(),
                        pos[:, 1].max(), new_i, new_j)
    if count > cap:
        return -count
    adopt_pairs(new_i, new_j, count, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs, n)
    pos_ref[:, :] = pos
    return count


@kernel
def adopt_pairs(new_i, new_j, count, pair_i, pair_j, pair_fs, pair_fn, pair_ft, n_pairs, n_particles):
    """Replace the ``n_pairs`` stored pairs by the ``count`` sorted pairs ``new_i, new_j``, carrying the
    history and last forces of every pair in both (:func:`match_pairs`, :func:`carry_history`)."""
    idx = match_pairs(pair_i, pair_j, n_pairs, new_i, new_j, count, n_particles)
    for values in (pair_fs, pair_fn, pair_ft):
        carry_history(values, idx, count)
    pair_i[:count] = new_i[:count]
    pair_j[:count] = new_j[:count]


def spatial_order(pos, radius) -> np.ndarray:
    """A numbering of the discs by rows of cells of height ``2 r_max``, bottom to top, and by ``x``
    within a row: ``pos[order]`` puts neighbours close in memory.

    The Verlet list is sorted by ``(i, j)``, so in this numbering consecutive pairs read nearby
    memory and each thread's block of pairs touches mostly its own discs, which makes a step
    faster on one thread and more so on two than in random numbering (docs/benchmarks.md);
    ``Specimen.generate`` numbers its discs so.
    """
    pos = np.asarray(pos, dtype=np.float64)
    row = np.floor((pos[:, 1] - pos[:, 1].min()) / (2.0 * float(np.max(radius)))).astype(np.int64)
    return np.lexsort((pos[:, 0], row))
