"""RGB pictures of a specimen: discs, walls and force chains (matplotlib Agg, no display).

Force chains are the particle-particle contacts drawn centre to centre with line width
proportional to the contact normal force ``f_n = N + P_s`` (seed Eq. 7), the largest 3 px.
"""

from __future__ import annotations

import numpy as np

from ..export import inside_cell

MAX_LINE_WIDTH = 3.0  # points, the strongest contact


def draw_specimen(snapshot: dict, radius, size_px=(240, 400), title: str = "", periodic: bool = False) -> np.ndarray:
    """``(height, width, 3)`` uint8 picture of a cell snapshot (``RecordBuffer.snapshots`` entry); in a
    ``periodic`` cell (centres wrapped, ``wall_pos`` its rectangle) the contacts across its edges are
    left out."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import EllipseCollection, LineCollection
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.02, 0.02, 0.96, 0.90 if title else 0.96))
    x, y = snapshot["x"], snapshot["y"]
    xl, xr, yb, yt = snapshot["wall_pos"]
    d = 2.0 * np.asarray(radius)
    ax.add_collection(EllipseCollection(d, d, np.zeros_like(d), units="xy", offsets=np.column_stack([x, y]),
                                        offset_transform=ax.transData, facecolors="#d9c7a3", edgecolors="#8c7853",
                                        linewidths=0.3))
    ci, cj, fn = snapshot["ci"], snapshot["cj"], snapshot["fn"]
    if periodic and len(ci):
        keep = inside_cell(x, y, ci, cj, xr - xl, yt - yb)
        ci, cj, fn = ci[keep], cj[keep], np.asarray(fn)[keep]
    if len(ci):
        fn = np.nan_to_num(np.asarray(fn, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
        width = MAX_LINE_WIDTH * np.clip(fn, 0.0, None) / max(float(fn.max()), 1e-30)
        segs = np.stack([np.column_stack([x[ci], y[ci]]), np.column_stack([x[cj], y[cj]])], axis=1)
        ax.add_collection(LineCollection(segs, linewidths=width, colors="#b0201b"))
    ax.plot([xl, xr, xr, xl, xl], [yb, yb, yt, yt, yb], color="k", lw=1.0)
    pad = 0.02 * (yt - yb)
    ax.set_xlim(xl - pad, xr + pad)
    ax.set_ylim(yb - pad, yt + pad)
    ax.set_aspect("equal")
    ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=8, y=0.98)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
