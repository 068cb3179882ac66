"""The specimen picture: discs, force chains and the box or cell, drawn on a matplotlib Axes.

One function draws it for the report (``reports.figures``) and for the env (``envs.render``). Force
chains are the particle-particle contacts drawn centre to centre with a line width proportional to the
contact normal force ``f_n = N + P_s`` (seed Eq. 7). The boundary decides which contacts are drawn
(``Boundary.drawn_pairs``: in a periodic cell the centres are wrapped, and the contacts across its
edges are left out). matplotlib is imported by the caller's layer, not by ``import dem_lab``.
"""

from __future__ import annotations

import numpy as np

#: line width (points) of the weakest and of the strongest drawn contact
LINE_WIDTH = (0.2, 3.0)
DISC_COLOURS = ("#d9d9d9", "#999999")   # face, edge
FORCE_COLOUR = "#8b0000"


def drawn_contacts(ci, cj, fn):
    """The contacts that carry a normal force: ``(i, j, f_n [N])`` with ``i, j >= 0`` and ``f_n`` finite, > 0."""
    ci, cj, fn = np.asarray(ci, dtype=int), np.asarray(cj, dtype=int), np.asarray(fn, dtype=float)
    ok = (ci >= 0) & (cj >= 0) & np.isfinite(fn) & (fn > 0)
    return ci[ok], cj[ok], fn[ok]


def draw_specimen(ax, x, y, radius, box, ci, cj, fn, boundary, fmax: float | None = None,
                  gid: str | None = None) -> None:
    """Draw discs of ``radius`` (m) at ``x, y`` (m), the force chains of contacts ``(ci, cj)`` with normal
    forces ``fn`` (N; the widest line at ``fmax``, default the largest drawn force) and the rectangle
    ``box`` ``[x_left, x_right, y_bottom, y_top]`` (m) of ``boundary`` (``dem_lab.boundary``) on ``ax``,
    with equal axes and a 2 % margin."""
    from matplotlib.collections import EllipseCollection, LineCollection
    from matplotlib.patches import Rectangle

    x, y, d = np.asarray(x, dtype=float), np.asarray(y, dtype=float), 2.0 * np.asarray(radius, dtype=float)
    ax.add_collection(EllipseCollection(d, d, np.zeros_like(d), units="xy", offsets=np.c_[x, y],
                                        offset_transform=ax.transData, facecolors=DISC_COLOURS[0],
                                        edgecolors=DISC_COLOURS[1], linewidths=0.2))
    ci, cj, fn = drawn_contacts(ci, cj, fn)
    left, right, bottom, top = (float(v) for v in box)
    keep = boundary.drawn_pairs(x, y, ci, cj, (left, right, bottom, top))
    ci, cj, fn = ci[keep], cj[keep], fn[keep]
    scale = fmax if fmax is not None else float(fn.max(initial=0.0))
    if fn.size and scale > 0:
        seg = np.stack([np.c_[x[ci], y[ci]], np.c_[x[cj], y[cj]]], axis=1)
        lo, hi = LINE_WIDTH
        ax.add_collection(LineCollection(seg, linewidths=lo + (hi - lo) * fn / scale, colors=FORCE_COLOUR, gid=gid))
    ax.add_patch(Rectangle((left, bottom), right - left, top - bottom, fill=False, lw=1.5, color="k"))
    pad = 0.02 * (right - left)
    ax.set_xlim(left - pad, right + pad)
    ax.set_ylim(bottom - pad, top + pad)
    ax.set_aspect("equal")
