"""Four rigid walls: the seed's box (section 3.2), servo-controlled platens (``cell.servo``).

The shape is ``wall_pos = [x_left, x_right, y_bottom, y_top]`` (m). The walls own the saved arrays of
their positions, velocities, loads and contact history (``core.state.WALL_FIELDS``), stresses from the
wall forces over the wall lengths (``cell.measurements.WallMeasurements``) and the wall servo.
"""

from __future__ import annotations

import json
import math
import numbers

import numpy as np

from .. import bounds
from ..core.neighbours import build_pairs
from ..validation import E_MAX, Bad, checked_walls, json_attr, within
from .base import Boundary


class Walls(Boundary):
    """Four walls (module docstring)."""

    name = "walls"
    label = "box"
    protocol = "random-jacobi-v2"
    shape_attr = "wall_pos"
    aspect = 2.0
    own_dims = ("wall",)   # of its own saved arrays
    discs_min = bounds.DISCS_MIN
    env_discs = bounds.ENV_DISCS

    def check_discs(self, name, n):
        return bounds.check_discs(name, n)

    def new_shape(self, width, height):
        return np.array([0.0, width, 0.0, height])


    def specimen(self, cls, pos, radius, shape, info=None):
        return cls(pos, radius, shape, {} if info is None else info)

    def specimen_of(self, cls, sim):
        return cls(sim.pos.copy(), sim.radius.copy(), sim.wall_pos.copy())

    def draw_centres(self, rng, radius, width, height):
        return np.column_stack([rng.uniform(radius, width - radius), rng.uniform(radius, height - radius)])

    def box(self, shape):
        return shape

    def area(self, shape):
        return (shape[1] - shape[0]) * (shape[3] - shape[2])

    def build_pairs(self, pos, radius, skin, shape, out_i, out_j):
        return build_pairs(pos, radius, skin, shape[0], shape[2], shape[1], shape[3], out_i, out_j)

    def library_name(self, n, e0, seed):
        return f"paper_{self.protocol}_n{int(n)}_e{e0:.4f}_seed{int(seed)}.nc"

    def specimen_data(self, shape):
        return {"wall_pos": ("wall", shape, {"units": "m",
                                             "long_name": "wall positions [x_left, x_right, y_bottom, y_top]"})}, {}

    def simulation_class(self):
        from ..core import Simulation
        return Simulation

    def measurements(self, sim, material, geometry, n_angle_bins):
        from ..cell.measurements import WallMeasurements
        return WallMeasurements(sim, material, geometry, n_angle_bins)

    def servo(self, fidelity, material, d_mean, measure):
        from ..cell.servo import WallServo
        return WallServo(fidelity, material, d_mean)

    def initial_attrs(self, shape):
        return {"cell_initial_wall_pos": json.dumps([float(v) for v in shape])}

    def initial_shape(self, attrs):
        return np.array(json.loads(attrs["cell_initial_wall_pos"]))

    def check_initial_attrs(self, attrs):
        w = json_attr(attrs, "cell_initial_wall_pos")
        if not (isinstance(w, list) and all(isinstance(v, numbers.Real) for v in w)):
            raise Bad(f"attribute cell_initial_wall_pos = {attrs['cell_initial_wall_pos']!r}: need 4 numbers (m)")
        checked_walls("attribute cell_initial_wall_pos", w)

    def check_state(self, s, radius, solid, step):
        w = s["wall_pos"]
        checked_walls("state_wall_pos", w)
        width, height = w[1] - w[0], w[3] - w[2]
        within("the walls' void ratio", width * height / solid - 1.0, 0.0, E_MAX)
        r_min = float(radius.min())
        within("state_wall_pos box width and height (m)", [width, height], 2.0 * r_min, math.inf, " m")
        for axis, (lo, hi) in enumerate(((w[0], w[1]), (w[2], w[3]))):
            outside = np.flatnonzero((s["pos"][:, axis] < lo) | (s["pos"][:, axis] > hi))
            if outside.size:
                i = int(outside[0])
                raise Bad(f"state_pos: disc {i} at {s['pos'][i].tolist()} m lies outside the walls {w.tolist()} m")
        within("|state_wall_vel| (m/s)", np.abs(s["wall_vel"]), 0.0, step, " m/s")
        within("state_wall_contacts", s["wall_contacts"], 0, radius.size)

    def saved_pairs(self, s, radius, reach, out_i, out_j):
        # the grid spans the centres (inside the walls, checked): as the kernels' search, it finds every pair
        pos = s["pos"]
        return build_pairs(pos, radius, reach, pos[:, 0].min(), pos[:, 1].min(), pos[:, 0].max(), pos[:, 1].max(),
                           out_i, out_j)
