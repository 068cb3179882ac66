"""Four rigid, frictional, axis-aligned walls (platens) bounding the biaxial specimen.

``wall_pos = [x_left, x_right, y_bottom, y_top]`` (m) and ``wall_vel`` (m/s, along each
wall's own normal axis) are prescribed by the caller; the stress servo that sets them lives
in ``dem_lab.cell.servo``. Each wall is an infinite line; the specimen is the rectangle they
bound. Walls use the particle-platen parameters of Table I and carry no adhesion (``P_s``
acts between particles only, seed section 3.1).

Wall ``w`` touches a disc along axis ``WALL_AXIS[w]``; ``WALL_SIDE[w]`` is +1 where the wall
lies below the disc on that axis (left, bottom) and -1 where above (right, top).
"""

from __future__ import annotations

import numpy as np

from .jit import kernel

LEFT, RIGHT, BOTTOM, TOP = 0, 1, 2, 3
WALL_NAMES = ("left", "right", "bottom", "top")
WALL_AXIS = np.array([0, 0, 1, 1], dtype=np.int64)
WALL_SIDE = np.array([1.0, -1.0, 1.0, -1.0])


@kernel(inline="always")
def wall_overlap(x_axis, r, wall_coord, side):
    """Overlap (m) of a disc of radius ``r`` at axis coordinate ``x_axis`` with a wall."""
    return r - side * (x_axis - wall_coord)


def check_walls(wall_pos) -> None:
    """Raise ``ValueError`` if walls are not finite or cross (left >= right, bottom >= top)."""
    w = np.asarray(wall_pos, dtype=float)
    if w.shape != (4,) or not np.all(np.isfinite(w)):
        raise ValueError(f"wall_pos = {w!r}: need 4 finite values [x_left, x_right, y_bottom, y_top] (m)")
    if w[LEFT] >= w[RIGHT]:
        raise ValueError(f"walls cross: x_left = {float(w[LEFT])!r} m >= x_right = {float(w[RIGHT])!r} m")
    if w[BOTTOM] >= w[TOP]:
        raise ValueError(f"walls cross: y_bottom = {float(w[BOTTOM])!r} m >= y_top = {float(w[TOP])!r} m")
