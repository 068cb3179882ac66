"""Measurements over the contact network: fabric, stability index, coordination, stress.

All functions take the arrays of a :class:`~dem_lab.core.simulation.Simulation`; they run at
record times, never inside the time-step loop.

* Contact normals histogram ``M(theta)`` (seed section 5), bins over [0, 180) degrees because a
  contact normal is undirected.
* Stability index ``rho = |f_s| / (f_n tan phi)`` with ``f_n = N + P_s`` (seed Eq. 6-7), its mean
  per orientation bin and overall; contacts with ``f_n <= 0`` are skipped.
* Fabric tensor ``phi = <n n>`` and anisotropy ``a = 2 (l1 - l2) / (l1 + l2)`` (Rothenburg &
  Bathurst 1989).
* Love-Weber average stress, compression positive, per unit thickness: for a slab of thickness
  ``t`` and area ``A``, ``sigma = -(1 / (A t)) sum_p sum_c f^c (x) (x^c - x^p)``; a
  particle-particle contact contributes ``F_i (x) (x_j - x_i)`` (F_i the force on i) and a wall
  contact ``F (x) (r - delta/2) n``. In a periodic cell the branch vector ``x_j - x_i`` is the
  minimum image (``periodic``) and ``A`` the cell's area: the Love-Weber average over the cell
  (Christoffersen et al. 1981), the cell's stress. A capillary bridge across a gap (``Material.capillary_range``,
  ``contact_law``) carries the force ``P_s n`` on i and adds to this sum like a contact.
* Contacts are overlapping pairs (coordination, fabric, normals, ``rho``); bridges across a gap
  are counted apart (``n_bridges``) and enter only the Love-Weber stress.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import periodic
from .contact_law import bridge_pull
from .jit import kernel
from .walls import WALL_AXIS, WALL_SIDE, wall_overlap


class NetworkSums(NamedTuple):
    """The raw sums of one pass over the contacts (:func:`network_sums`)."""

    normals: np.ndarray      #: contact normals histogram ``M(theta)``, shape (n_bins,)
    rho_sum: np.ndarray      #: sum of the stability index rho per orientation bin
    rho_count: np.ndarray    #: contacts with ``f_n > 0`` per orientation bin
    per_disc: np.ndarray     #: contacts of each disc, walls included, shape (N,)
    fabric: np.ndarray       #: ``[sum nx nx, sum nx ny, sum ny ny]``
    love_weber: np.ndarray   #: Love-Weber sums ``[xx, xy, yx, yy]`` (N m, tension positive)
    n_pp: int                #: particle-particle contacts
    n_sum: float             #: sum of their normal forces ``N`` (N, without ``P_s``)
    rho_total: float         #: sum of rho over all contacts with ``f_n > 0``
    rho_n: int               #: their number
    n_bridges: int           #: capillary bridges across a gap, ``0 <= gap < capillary_range`` (not contacts)


def network_sums(sim, n_bins: int) -> NetworkSums:
    """:func:`contact_network` over the contacts of a ``Simulation`` or ``PeriodicSimulation`` under its
    contact law (``Simulation.pair_law``)."""
    c = sim.contacts
    if sim.boundary == "periodic":
        walls, frame = (WALL_AXIS, WALL_SIDE, np.zeros(4)), cell_frame(sim)
    else:
        walls, frame = (sim.wall_axis, sim.wall_side, sim.wall_pos), None
    return NetworkSums(*contact_network(sim.pos, sim.radius, c.pair_i, c.pair_j, c.pair_fn, c.pair_ft,
                                        int(c.n_pairs[0]), c.wall_fn, c.wall_ft, *walls, sim.pair_law(),
                                        n_bins, frame))


def cell_frame(sim) -> np.ndarray:
    """The pair frame (``periodic``) of a ``PeriodicSimulation`` as it is now, for measurements."""
    return periodic.new_frame(sim.cell_h, sim.cell_grad, sim.dt, sim.reach)


@kernel(inline="always")
def add_branch(lw, fx, fy, dx, dy):
    """Add a contact's ``f (x) d`` (force ``(fx, fy)`` on i, branch ``d = (dx, dy)`` from i to j) to the
    Love-Weber sums ``lw = [xx, xy, yx, yy]`` (module docstring)."""
    lw[0] += fx * dx
    lw[1] += fx * dy
    lw[2] += fy * dx
    lw[3] += fy * dy


@kernel
def contact_network(pos, radius, pair_i, pair_j, pair_fn, pair_ft, n_pairs, wall_fn, wall_ft,
                    wall_axis, wall_side, wall_pos, law, n_bins, frame=None):
    """One pass over contacts under the pair law ``law`` (``contact_law.PairLaw``: ``P_s``, the capillary
    range and the friction of the stability index); returns the raw sums the cell turns into a record, in the order of
    the fields of :class:`NetworkSums` (which :func:`network_sums` wraps them in). ``frame``: a
    periodic cell's pair frame (minimum-image branch vectors; its discs touch no wall)."""
    n = pos.shape[0]
    hist = np.zeros(n_bins)
    rho_sum = np.zeros(n_bins)
    rho_cnt = np.zeros(n_bins)
    per_disc = np.zeros(n, dtype=np.int64)
    fabric = np.zeros(3)
    lw = np.zeros(4)
    n_pp = 0
    n_sum = 0.0
    rho_total = 0.0
    rho_n = 0
    n_bridges = 0
    p_s, mu = law.p_s, law.mu
    for k in range(n_pairs):
        i = pair_i[k]
        j = pair_j[k]
        dx = pos[j, 0] - pos[i, 0]
        dy = pos[j, 1] - pos[i, 1]
        if frame is not None:
            dx, dy = periodic.minimum_image(frame, dx, dy)
        d2 = dx * dx + dy * dy
        reach = radius[i] + radius[j]
        if d2 >= reach * reach:
            bridged, fx, fy = bridge_pull(dx, dy, d2, reach, law.capillary_range, p_s)
            if bridged:
                n_bridges += 1
                add_branch(lw, fx, fy, dx, dy)
            continue
        d = math.sqrt(d2)
        nx = dx / d
        ny = dy / d
        n_pp += 1
        per_disc[i] += 1
        per_disc[j] += 1
        theta = math.degrees(math.atan2(ny, nx)) % 180.0
        b = min(int(theta / 180.0 * n_bins), n_bins - 1)
        hist[b] += 1.0
        fabric[0] += nx * nx
        fabric[1] += nx * ny
        fabric[2] += ny * ny
        net_n = pair_fn[k] - p_s
        t = pair_ft[k]
        fx = -net_n * nx - t * ny
        fy = -net_n * ny + t * nx
        add_branch(lw, fx, fy, dx, dy)
        n_sum += pair_fn[k]
        f_n = pair_fn[k] + p_s
        if f_n > 0.0 and mu > 0.0:
            rho = abs(t) / (f_n * mu)
            rho_sum[b] += rho
            rho_cnt[b] += 1.0
            rho_total += rho
            rho_n += 1
    for i in range(n):
        for w in range(4):
            fn = wall_fn[i, w]
            if fn <= 0.0 and wall_ft[i, w] == 0.0:
                continue
            per_disc[i] += 1
            ax = wall_axis[w]
            side = wall_side[w]
            nx = -side if ax == 0 else 0.0
            ny = -side if ax == 1 else 0.0
            overlap = wall_overlap(pos[i, ax], radius[i], wall_pos[w], side)
            arm = radius[i] - 0.5 * overlap
            t = wall_ft[i, w]
            fx = -fn * nx - t * ny
            fy = -fn * ny + t * nx
            lw[0] += fx * arm * nx
            lw[1] += fx * arm * ny
            lw[2] += fy * arm * nx
            lw[3] += fy * arm * ny
    return hist, rho_sum, rho_cnt, per_disc, fabric, lw, n_pp, n_sum, rho_total, rho_n, n_bridges


def fabric_anisotropy(fabric_sums) -> float:
    """``a = 2 (l1 - l2) / (l1 + l2)`` of the 2D fabric tensor from ``[sum nxnx, sum nxny, sum nyny]``."""
    xx, xy, yy = fabric_sums
    tr = xx + yy
    if tr <= 0.0:
        return 0.0
    diff = math.sqrt((xx - yy) ** 2 + 4.0 * xy * xy)
    return 2.0 * diff / tr


def mechanical_coordination(per_disc) -> float:
    """Coordination without rattlers, ``(sum c - N1) / (N - N0 - N1)`` (Thornton 2000).

    ``per_disc`` counts each disc's contacts (walls included); N0, N1 are the discs with 0 and 1
    contacts.
    """
    n0 = int(np.sum(per_disc == 0))
    n1 = int(np.sum(per_disc == 1))
    rest = per_disc.size - n0 - n1
    if rest <= 0:
        return 0.0
    return float((per_disc.sum() - n1) / rest)


@kernel
def wall_overlap_sums(pos, radius, wall_pos, wall_axis, wall_side):
    """Per wall, the sum over discs of the positive overlaps (``walls.wall_overlap``, m).

    Times the platen stiffness ``k'_N t`` it is the load the wall contact springs alone carry
    (the cell's servo reads it, ``cell.measurements.CellMeasurements.elastic_wall_stresses``).
    """
    out = np.zeros(4)
    for i in range(pos.shape[0]):
        for w in range(4):
            d = wall_overlap(pos[i, wall_axis[w]], radius[i], wall_pos[w], wall_side[w])
            if d > 0.0:
                out[w] += d
    return out


@kernel
def elastic_cell_sums(pos, radius, pair_i, pair_j, pair_fs, n_pairs, law, frame):
    """The Love-Weber sums ``[xx, xy, yx, yy]`` (N m, tension positive, as :func:`contact_network`) of a
    periodic cell's contacts under ``law`` (``contact_law.PairLaw``) with their elastic forces only:
    normal ``k_N delta - P_s`` and the tangential spring ``pair_fs``, which is what the contacts carry at
    rest (the dashpots add a
    viscous stress while the cell deforms; the cell's servo reads these, as the walls' reads the
    wall springs, ``wall_overlap_sums``). Also the number of touching pairs whose minimum image
    reaches across the cell's edges along each axis (``[x, y]``: the pairs a wall there would cut). A
    capillary bridge across a gap below ``law.capillary_range`` (m) adds its pull ``P_s n`` on i, as in
    :func:`contact_network` (it is elastic: no dashpot)."""
    lw = np.zeros(4)
    across = np.zeros(2, dtype=np.int64)
    kn, p_s = law.kn, law.p_s
    for k in range(n_pairs):
        i = pair_i[k]
        j = pair_j[k]
        rx = pos[j, 0] - pos[i, 0]
        ry = pos[j, 1] - pos[i, 1]
        dx, dy = periodic.minimum_image(frame, rx, ry)
        d2 = dx * dx + dy * dy
        reach = radius[i] + radius[j]
        if d2 >= reach * reach:
            bridged, fx, fy = bridge_pull(dx, dy, d2, reach, law.capillary_range, p_s)
            if bridged:
                add_branch(lw, fx, fy, dx, dy)
            continue
        d = math.sqrt(d2)
        nx = dx / d
        ny = dy / d
        net_n = kn * (reach - d) - p_s
        t = pair_fs[k]
        fx = -net_n * nx - t * ny
        fy = -net_n * ny + t * nx
        add_branch(lw, fx, fy, dx, dy)
        sx = frame[periodic.H_INV] * (rx - dx) + frame[periodic.H_INV + 1] * (ry - dy)
        sy = frame[periodic.H_INV + 2] * (rx - dx) + frame[periodic.H_INV + 3] * (ry - dy)
        if abs(sx) > 0.5:
            across[0] += 1
        if abs(sy) > 0.5:
            across[1] += 1
    return lw, across


@kernel
def unbalanced_force_sum(force):
    """Sum over discs of ``|F_net|`` (N), for Yade's unbalanced force ratio."""
    s = 0.0
    for i in range(force.shape[0]):
        s += math.sqrt(force[i, 0] ** 2 + force[i, 1] ** 2)
    return s
