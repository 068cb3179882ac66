"""RGB pictures of a specimen: discs, walls or cell, and force chains (matplotlib Agg, no display).

The picture is the report's (``dem_lab.picture.draw_specimen``): force chains are the particle-particle
contacts drawn centre to centre with line width proportional to the contact normal force
``f_n = N + P_s`` (seed Eq. 7); the boundary decides which contacts are drawn.
"""

from __future__ import annotations

import numpy as np

from ..boundary import WALLS
from ..picture import draw_specimen as draw


def draw_specimen(snapshot: dict, radius, size_px=(240, 400), title: str = "", boundary=WALLS) -> np.ndarray:
    """``(height, width, 3)`` uint8 picture of a cell snapshot (``RecordBuffer.snapshots`` entry) of a
    specimen bounded by ``boundary`` (``dem_lab.boundary``; in a periodic cell the centres are wrapped,
    ``wall_pos`` is its rectangle, and the contacts across its edges are left out)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.02, 0.02, 0.96, 0.90 if title else 0.96))
    draw(ax, snapshot["x"], snapshot["y"], radius, snapshot["wall_pos"], snapshot["ci"], snapshot["cj"],
         snapshot["fn"], boundary)
    ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=8, y=0.98)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
