"""A doubly periodic cell whose shape follows a prescribed velocity gradient (a sibling of ``walls``).

The cell is the parallelogram ``{h s : 0 <= s < 1}`` spanned by the columns of ``h`` (m, a 2 x 2
matrix; a rectangle ``L_x x L_y`` is ``h = diag(L_x, L_y)``), repeated without end in both
directions; its origin stays put. The caller prescribes the velocity gradient ``L`` (1/s, any
2 x 2 matrix: the two normal components strain the cell, the off-diagonal ones shear or rotate
it) and the cell deforms homogeneously, ``dh/dt = L h``, by the exact map of a step,
``h <- A h`` with ``A = exp(dt L)`` (:func:`expm2`).

Homogeneous deformation, the affine part imposed and the fluctuations integrated (as Yade's
periodic cell with ``homoDeform``): a disc's velocity ``v`` is the homogeneous flow ``L x`` plus
its *fluctuation* ``v'``, and the kernels store and integrate ``v'`` (``Simulation.vel``). Per
step (``integrator.advance_cell_range``)

    v'_{n+1/2} = v'_{n-1/2} + dt F_n / m,      x_{n+1} = A x_n + dt v'_{n+1/2},

so a disc without contacts keeps its reduced coordinates ``s = h^-1 x`` exactly as the cell
deforms, and a change of ``L`` changes the flow of every disc at once (its fluctuation is kept).
The term ``-L v'`` of the exact equation of the fluctuation (the flow carrying the fluctuation
with it) is left out: its time scale is ``1 / |L|``, seconds to hours at the cell's strain rates,
against the microseconds of the contact dashpots. Spins are not split (the cells of dem-lab
apply no rotation).

Contacts by minimum image: the branch vector of a pair is ``d = x_j - x_i - h round(h^-1 (x_j -
x_i))`` (:func:`minimum_image`) and its relative velocity ``v'_j - v'_i + L d``
(:func:`flow_velocity`: the velocity of the image of ``j`` relative to ``i`` in the flow); the
contact law, adhesion and tangential history are those of ``contact_law``. A pair is the pair of
discs ``(i, j)`` whichever image touches (the cell is too wide for two images of one disc to touch
another: :func:`build_pairs`), so positions are never wrapped into the cell: a disc crossing an
edge keeps its place in the Verlet list, its contacts and their history, and nothing happens to
it (pictures wrap the centres, :func:`wrapped`).

The step kernel (``stepping.run_steps``) sees the cell as the boundary tuple
``cell = (cell_h, cell_grad, cell_h_ref)`` (``state.CELL_FIELDS``): the shape, the velocity
gradient, and the shape at the last Verlet build. The functions the kernel calls through
``boundary`` (:func:`start_call`, :func:`rebuild_pairs`, :func:`before_pass`, :func:`pair_frame`,
:func:`after_pass`) are the same roles as those of ``walls``. Per step they fill the pair
*frame*, a small array read by every pair (layout ``H`` .. ``CUT`` below). The Verlet list stays
valid while every disc has moved less than ``(skin - |M - I| cut) / 2`` from where the
deformation since the build (``M = h h_ref^-1``, Frobenius norm) would have carried it, with
``cut = 2 r_max + skin + capillary_range`` the longest pair reach of the list (``stepping``).
"""

from __future__ import annotations

import math

import numpy as np

from .jit import kernel
from .neighbours import adopt_pairs, append_sorted, cell_members
from .status import STATUS_CELL_TOO_SMALL, STATUS_OK, STATUS_OVERFLOW

# the pair frame: slots of the array every pair reads (row-major 2 x 2 matrices)
H = 0          # h of this step
H_INV = 4      # h^-1
GRAD = 8       # L (1/s)
STEP = 12      # A = exp(dt L)
FROM_REF = 16  # M = h_{n+1} h_ref^-1, the deformation since the last Verlet build
ALLOW2 = 20    # squared displacement (m^2) a disc may make before a rebuild (< 0: rebuild now)
CUT = 21       # 2 r_max + list distance (m), the longest pair reach
FRAME_SIZE = 22
#: a Verlet build needs the cell at least this many pair reaches wide (the 3 x 3 cells of the list distinct)
MIN_CELLS = 3


@kernel(inline="always")
def minimum_image(frame, dx, dy):
    """The branch vector ``d - h round(h^-1 d)`` (m) of the raw difference ``d = (dx, dy)`` of two centres:
    the nearest image. Exact (``d`` itself) for pairs that do not reach across an edge."""
    sx = frame[H_INV] * dx + frame[H_INV + 1] * dy
    sy = frame[H_INV + 2] * dx + frame[H_INV + 3] * dy
    kx = math.floor(sx + 0.5)
    ky = math.floor(sy + 0.5)
    return dx - (frame[H] * kx + frame[H + 1] * ky), dy - (frame[H + 2] * kx + frame[H + 3] * ky)


@kernel(inline="always")
def flow_velocity(frame, dx, dy):
    """The homogeneous flow across a branch vector ``d`` (m): ``L d`` (m/s)."""
    return frame[GRAD] * dx + frame[GRAD + 1] * dy, frame[GRAD + 2] * dx + frame[GRAD + 3] * dy


@kernel(inline="always")
def carry(frame, x, y):
    """The point ``(x, y)`` carried by the step's homogeneous deformation: ``A (x, y)`` (m)."""
    return frame[STEP] * x + frame[STEP + 1] * y, frame[STEP + 2] * x + frame[STEP + 3] * y


@kernel
def next_shape(frame, h, out):
    """``out = A h``: the cell's shape after the step."""
    for c in range(2):
        out[0, c], out[1, c] = carry(frame, h[0, c], h[1, c])


@kernel
def expm2(m00, m01, m10, m11):
    """``exp(M)`` of a 2 x 2 matrix, row-major: ``e^tau (c I + f (M - tau I))`` with ``tau = tr M / 2``,
    ``c, f = cosh s, sinh(s) / s`` and ``s^2 = -det(M - tau I)`` (``cos``, ``sin`` when ``s^2 < 0``), since
    ``(M - tau I)^2 = s^2 I``. A diagonal ``M`` gives ``exp`` of its entries exactly."""
    if m01 == 0.0 and m10 == 0.0:
        return math.exp(m00), 0.0, 0.0, math.exp(m11)
    tau = 0.5 * (m00 + m11)
    s2 = (m00 - tau) * (m00 - tau) + m01 * m10
    if s2 > 0.0:
        s = math.sqrt(s2)
        c, f = math.cosh(s), math.sinh(s) / s
    elif s2 < 0.0:
        s = math.sqrt(-s2)
        c, f = math.cos(s), math.sin(s) / s
    else:
        c, f = 1.0, 1.0
    e = math.exp(tau)
    return e * (c + f * (m00 - tau)), e * f * m01, e * f * m10, e * (c + f * (m11 - tau))


@kernel
def set_shape(frame, h):
    """Write ``h`` and ``h^-1`` into the pair frame."""
    det = h[0, 0] * h[1, 1] - h[0, 1] * h[1, 0]
    frame[H], frame[H + 1], frame[H + 2], frame[H + 3] = h[0, 0], h[0, 1], h[1, 0], h[1, 1]
    frame[H_INV], frame[H_INV + 1] = h[1, 1] / det, -h[0, 1] / det
    frame[H_INV + 2], frame[H_INV + 3] = -h[1, 0] / det, h[0, 0] / det


@kernel
def new_frame(h, grad, dt, cut):
    """The pair frame of a cell of shape ``h`` under velocity gradient ``grad`` (1/s) with steps ``dt`` (s)
    and pairs reaching at most ``cut`` (m)."""
    frame = np.zeros(FRAME_SIZE)
    set_shape(frame, h)
    for a in range(4):
        frame[GRAD + a] = grad[a // 2, a % 2]
    frame[STEP], frame[STEP + 1], frame[STEP + 2], frame[STEP + 3] = expm2(dt * grad[0, 0], dt * grad[0, 1],
                                                                           dt * grad[1, 0], dt * grad[1, 1])
    frame[CUT] = cut
    return frame


@kernel
def cell_widths(h):
    """The distances (m) between the cell's opposite edges: across the edges spanned by the second
    column of ``h`` (along the first), and across those spanned by the first."""
    area = abs(h[0, 0] * h[1, 1] - h[0, 1] * h[1, 0])
    return area / math.hypot(h[0, 1], h[1, 1]), area / math.hypot(h[0, 0], h[1, 0])


@kernel
def build_pairs(pos, radius, skin, h, out_i, out_j):
    """Fill ``out_i, out_j`` with the Verlet pairs of a periodic cell of shape ``h``: every ``i < j`` whose
    minimum-image distance is below ``r_i + r_j + skin``, sorted by ``(i, j)``; return their number (all
    of them even when ``out_i`` is shorter), or -1 when the cell is less than ``MIN_CELLS`` pair reaches
    ``2 r_max + skin`` wide in some direction.

    A cell list in reduced coordinates ``s = h^-1 x`` (wrapped into [0, 1)), ``n_a >= 3`` cells along
    each axis with ``n_a`` at most the cell's width over the reach: two centres closer than the reach
    lie in the same or neighbouring cells (modulo ``n_a``), and no disc meets two images of another.
    """
    n = pos.shape[0]
    reach_max = 2.0 * radius.max() + skin
    wide_x, wide_y = cell_widths(h)
    nx = int(wide_x / reach_max)
    ny = int(wide_y / reach_max)
    if nx < MIN_CELLS or ny < MIN_CELLS:
        return -1
    frame = np.zeros(FRAME_SIZE)
    set_shape(frame, h)
    cell_of = np.empty(n, dtype=np.int64)
    for i in range(n):
        sx = frame[H_INV] * pos[i, 0] + frame[H_INV + 1] * pos[i, 1]
        sy = frame[H_INV + 2] * pos[i, 0] + frame[H_INV + 3] * pos[i, 1]
        cx = min(max(int((sx - math.floor(sx)) * nx), 0), nx - 1)
        cy = min(max(int((sy - math.floor(sy)) * ny), 0), ny - 1)
        cell_of[i] = cy * nx + cx
    start, members = cell_members(cell_of, nx * ny)
    buf = np.empty(n, dtype=np.int64)
    npairs = 0
    for i in range(n):
        cx = cell_of[i] % nx
        cy = cell_of[i] // nx
        nb = 0
        for dy in range(-1, 2):
            yy = (cy + dy) % ny
            for dx in range(-1, 2):
                cc = yy * nx + (cx + dx) % nx
                for k in range(start[cc], start[cc + 1]):
                    j = members[k]
                    if j <= i:
                        continue
                    ddx, ddy = minimum_image(frame, pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1])
                    reach = radius[i] + radius[j] + skin
                    if ddx * ddx + ddy * ddy < reach * reach:
                        buf[nb] = j
                        nb += 1
        npairs = append_sorted(buf, nb, i, out_i, out_j, npairs)
    return npairs


def wrapped(pos, h) -> np.ndarray:
    """Copies of the centres moved into the cell ``{h s : 0 <= s < 1}`` by whole cell vectors (for
    pictures and files; the kernels never wrap)."""
    h = np.asarray(h, dtype=float)
    s = np.asarray(pos, dtype=float) @ np.linalg.inv(h).T
    return pos - np.floor(s) @ h.T


# -- the boundary roles of the step kernel (see ``boundary``) ----------------------------------------
@kernel
def start_call(bound, discs, contacts, skin, dt):
    """What a call of the step kernel keeps for the cell: ``(frame, h_next)``, the pair frame and the
    shape after the step; ``skin`` is the list distance (``stepping``: skin plus capillary range)."""
    return new_frame(bound[0], bound[1], dt, 2.0 * discs[3].max() + skin), np.empty((2, 2))


@kernel
def rebuild_pairs(bound, discs, contacts, skin, n_pairs):
    """Rebuild the Verlet list by minimum image (:func:`build_pairs`), carrying each surviving pair's
    history (``neighbours.adopt_pairs``); the displacement references ``pos_ref`` and ``cell_h_ref`` become
    the present. Returns ``(count, status)``: ``STATUS_OVERFLOW`` with the count needed (nothing changed)
    or ``STATUS_CELL_TOO_SMALL``."""
    h, h_ref = bound[0], bound[2]
    pos, radius, pos_ref = discs[0], discs[3], discs[6]
    pair_i, pair_j = contacts[0], contacts[1]
    cap = pair_i.shape[0]
    new_i = np.empty(cap, dtype=np.int64)
    new_j = np.empty(cap, dtype=np.int64)
    count = build_pairs(pos, radius, skin, h, new_i, new_j)
    if count < 0:
        return 0, STATUS_CELL_TOO_SMALL
    if count > cap:
        return count, STATUS_OVERFLOW
    adopt_pairs(new_i, new_j, count, pair_i, pair_j, contacts[2], contacts[3], contacts[4], n_pairs, pos.shape[0])
    pos_ref[:, :] = pos
    h_ref[:, :] = h
    return count, STATUS_OK


@kernel
def before_pass(bound, side, discs, skin, dt, rebuilt):
    """Set the pair frame of this step: ``h``, ``h^-1``, the shape after the step ``h_next = A h``, the
    deformation since the last build ``M`` and the displacement it leaves for the Verlet list (module
    docstring)."""
    frame, h_next = side
    h, h_ref = bound[0], bound[2]
    set_shape(frame, h)
    next_shape(frame, h, h_next)
    det = h_ref[0, 0] * h_ref[1, 1] - h_ref[0, 1] * h_ref[1, 0]
    r00, r01, r10, r11 = h_ref[1, 1] / det, -h_ref[0, 1] / det, -h_ref[1, 0] / det, h_ref[0, 0] / det
    m00 = h_next[0, 0] * r00 + h_next[0, 1] * r10
    m01 = h_next[0, 0] * r01 + h_next[0, 1] * r11
    m10 = h_next[1, 0] * r00 + h_next[1, 1] * r10
    m11 = h_next[1, 0] * r01 + h_next[1, 1] * r11
    frame[FROM_REF], frame[FROM_REF + 1], frame[FROM_REF + 2], frame[FROM_REF + 3] = m00, m01, m10, m11
    strain = math.sqrt((m00 - 1.0) ** 2 + m01 * m01 + m10 * m10 + (m11 - 1.0) ** 2)
    allow = 0.5 * (skin - strain * frame[CUT])
    frame[ALLOW2] = allow * allow if allow > 0.0 else -1.0


@kernel
def pair_frame(bound, side):
    """The frame the pairs read: the array of :func:`before_pass`."""
    return side[0]


@kernel
def after_pass(bound, side, discs, contacts, plan, blk, step, skin):
    """After the step's pass: the cell takes its new shape unless a disc went non-finite. Returns
    ``(escaped, limit)``: no disc can leave a periodic cell (``n``), and the squared displacement
    beyond which the Verlet list must be rebuilt."""
    n = discs[0].shape[0]
    if blk[1].min() < n:
        return n, 0.0
    bound[0][:, :] = side[1]
    return n, side[0][ALLOW2]


def check_cell(h) -> np.ndarray:
    """Validate a cell shape: a finite 2 x 2 matrix of positive determinant (m); a pair ``(L_x, L_y)``
    means the rectangle ``diag(L_x, L_y)``. Returns it as a float64 2 x 2 array."""
    h = np.array(h, dtype=np.float64)
    if h.shape == (2,):
        h = np.diag(h)
    if h.shape != (2, 2) or not np.all(np.isfinite(h)):
        raise ValueError(f"cell = {h.tolist()!r}: need a finite 2 x 2 matrix of edge vectors (columns, m) or the "
                         "side lengths (L_x, L_y) of a rectangle (m)")
    if not np.linalg.det(h) > 0.0:
        raise ValueError(f"cell = {h.tolist()!r}: its edge vectors (columns, m) must span a positive area")
    return h


def check_gradient(grad) -> np.ndarray:
    """Validate a velocity gradient (1/s): a finite 2 x 2 matrix."""
    g = np.array(grad, dtype=np.float64)
    if g.shape != (2, 2) or not np.all(np.isfinite(g)):
        raise ValueError(f"velocity gradient = {g.tolist()!r}: need a finite 2 x 2 matrix (1/s)")
    return g
