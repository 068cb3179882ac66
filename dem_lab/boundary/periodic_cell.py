"""A doubly periodic cell (``core.periodic``): no walls, a cell that deforms by its velocity gradient.

The shape is the cell's ``h`` (2 x 2, its edge vectors as the columns, m; rectangular when generated).
The cell owns the saved arrays of its shape, velocity gradient and reference shape
(``core.state.CELL_FIELDS``), its stress is the Love-Weber average over the cell
(``cell.measurements.PeriodicMeasurements``) and the servo sets its strain rates
(``cell.periodic_servo.PeriodicServo``). Pictures show the centres wrapped into the cell and leave out
the contacts that reach across its edges.
"""

from __future__ import annotations

import json
import numbers

import numpy as np

from .. import bounds
from ..core import periodic
from ..validation import E_MAX, REDUCED_MAX, Bad, json_attr, within
from .base import Boundary


def checked_cell(name: str, h) -> None:
    """``core.periodic.check_cell`` of ``h``, refused as ``validation.Bad`` naming ``name``."""
    try:
        periodic.check_cell(h)
    except ValueError as exc:
        raise Bad(f"{name}: {exc}") from None


def inside_cell(x, y, i, j, width, height) -> np.ndarray:
    """Which pairs ``(i, j)`` of wrapped centres ``x, y`` (m, ``periodic.wrapped`` into a ``width x height``
    rectangle) are drawn as a straight line inside the cell: those not reaching across an edge (a
    pair's branch is shorter than half the cell, so a longer difference is across an edge)."""
    return (np.abs(x[j] - x[i]) < 0.5 * width) & (np.abs(y[j] - y[i]) < 0.5 * height)


class PeriodicCell(Boundary):
    """A periodic cell (module docstring)."""

    name = "periodic"
    label = "periodic cell"
    protocol = "periodic-random-jacobi-v1"
    shape_attr = "cell"
    aspect = 1.0   # no platens, so no end restraint to keep away from the middle
    own_dims = ("xy", "edge")   # of its own saved arrays
    discs_min = bounds.PERIODIC_DISCS_MIN
    env_discs = bounds.ENV_PERIODIC_DISCS

    def check_discs(self, name, n):
        return bounds.check_periodic_discs(name, n)

    def new_shape(self, width, height):
        return np.diag([width, height])

    def checked_shape(self, shape):
        return periodic.check_cell(shape)

    def specimen(self, cls, pos, radius, shape, info=None):
        return cls(pos, radius, None, {} if info is None else info, cell=shape)

    def specimen_of(self, cls, sim):
        return cls(periodic.wrapped(sim.pos, sim.cell_h), sim.radius.copy(), None, cell=sim.cell_h.copy())

    def draw_centres(self, rng, radius, width, height):
        n = radius.size
        return np.column_stack([rng.uniform(0.0, width, n), rng.uniform(0.0, height, n)])

    def box(self, shape):
        return np.array([0.0, shape[0, 0], 0.0, shape[1, 1]])   # the cell's origin stays at 0

    def cell_of(self, shape):
        return shape

    def settled(self, pos, shape):
        return periodic.wrapped(pos, shape)

    def area(self, shape):
        return float(np.linalg.det(shape))

    def build_pairs(self, pos, radius, skin, shape, out_i, out_j):
        return periodic.build_pairs(pos, radius, skin, shape, out_i, out_j)

    def library_name(self, n, e0, seed):
        return f"paper_{self.protocol}_periodic_n{int(n)}_e{e0:.4f}_seed{int(seed)}.nc"

    def specimen_data(self, shape):
        return ({"cell": (("xy", "edge"), shape, {"units": "m", "long_name": "periodic cell shape h: its "
                                                  "edge vectors are the columns"})}, {"boundary": self.name})

    def simulation_class(self):
        from ..core import PeriodicSimulation
        return PeriodicSimulation

    def measurements(self, sim, material, geometry, n_angle_bins):
        from ..cell.measurements import PeriodicMeasurements
        return PeriodicMeasurements(sim, material, geometry, n_angle_bins)

    def servo(self, fidelity, material, d_mean, measure):
        from ..cell.periodic_servo import PeriodicServo
        return PeriodicServo(fidelity, material, d_mean, measure)

    def initial_attrs(self, shape):
        return {"boundary": self.name,
                "boundary_note": "doubly periodic cell: sigma1, sigma3 are the Love-Weber average over the cell; "
                                 "snap_wall_pos is the cell's rectangle [0, h_xx, 0, h_yy], snap_x, snap_y the centres "
                                 "wrapped into it (docs/physics.md, Periodic cell)",
                "cell_initial_shape": json.dumps(np.asarray(shape, dtype=float).tolist())}

    def initial_shape(self, attrs):
        return np.array(json.loads(attrs["cell_initial_shape"]))

    def check_initial_attrs(self, attrs):
        shape = np.array(json_attr(attrs, "cell_initial_shape"), dtype=object)
        if shape.shape != (2, 2) or not all(isinstance(v, numbers.Real) for v in shape.ravel()):
            raise Bad(f"attribute cell_initial_shape = {attrs['cell_initial_shape']!r}: need a 2 x 2 matrix (m)")
        checked_cell("attribute cell_initial_shape", shape.astype(float))

    def check_state(self, s, radius, solid, step):
        for name in ("cell_h", "cell_h_ref"):
            checked_cell(f"state_{name}", s[name])
        h = s["cell_h"]
        within("the cell's void ratio", abs(np.linalg.det(h)) / solid - 1.0, 0.0, E_MAX)
        within("|state_cell_grad| x cell width (m/s)", np.abs(s["cell_grad"]).max() * np.abs(h).sum(), 0.0, step,
               " m/s")
        reduced = s["pos"] @ np.linalg.inv(h).T
        within("state_pos in cell coordinates", reduced, -REDUCED_MAX, REDUCED_MAX)

    def saved_pairs(self, s, radius, reach, out_i, out_j):
        return periodic.build_pairs(s["pos"], radius, reach, s["cell_h"], out_i, out_j)

    def drawn_pairs(self, x, y, ci, cj, box):
        return inside_cell(x, y, ci, cj, box[1] - box[0], box[3] - box[2])
