"""The interface every boundary implements: what bounds the discs, as one object.

A boundary (:class:`Boundary`; the two are ``walled.Walls`` and ``periodic_cell.PeriodicCell``, their
objects ``dem_lab.boundary.WALLS`` and ``PERIODIC``) answers every question the layers above the Numba
core ask about what bounds the discs, so that none of them tests a name:

* the specimen: its disc-count bound, default aspect, generation protocol and library name, how its
  centres are drawn, relaxed and numbered, its shape (the walls' ``wall_pos`` or the cell's ``cell``)
  and how a specimen file holds it;
* the cell: the simulation class of the core, the initial geometry, the measurements (its stress
  measure), the servo (how a stress target actuates it);
* the files: the ``state_<name>`` arrays of a saved cell and their dims, the result attrs of the initial
  shape, and their checks when a file is read (``dem_lab.validation``);
* the pictures: which contacts a picture of a snapshot draws.

The step kernel picks its boundary from the type of the tuple it is given (``core.boundary``); this
object is the Python side of the same choice. Its :attr:`~Boundary.name` is the value of the
``boundary`` argument and of the ``boundary`` attr of files (absent means walls: files written before
periodic cells existed).
"""

from __future__ import annotations

import numpy as np

from ..core.packing import relax_overlaps
from ..core.state import PAIR_FIELDS, WALL_HISTORY_FIELDS

#: dims of the discs' ``state_<name>`` arrays in a saved cell, of either boundary (every array of
#: ``Simulation.state_dict`` but the radius, which the results hold, and the boundary's own)
DISC_DIMS = {"pos": ("particle", "xy"), "vel": ("particle", "xy"), "omega": ("particle",),
             "pos_ref": ("particle", "xy"), "force": ("particle", "xy"), "torque": ("particle",),
             **{name: ("particle", "wall") for name in WALL_HISTORY_FIELDS},
             **{name: ("pair",) for name in PAIR_FIELDS}}


class Boundary:
    """What bounds the discs (module docstring). Subclasses set the class attributes and implement the
    methods that raise ``NotImplementedError`` here."""

    #: the ``boundary`` argument's value and the files' ``boundary`` attr
    name: str = ""
    #: what a command line calls the specimen's bounding shape
    label: str = ""
    #: the specimen generation protocol (``dem_lab.specimen``)
    protocol: str = ""
    #: height / width of a generated specimen unless told
    aspect: float = 1.0
    #: the least disc count of a specimen (``dem_lab.bounds``)
    discs_min: int = 1
    #: the bound of the env's disc count on this boundary (``dem_lab.bounds``, docs/limits.md)
    env_discs = None
    #: the ``Specimen`` attribute holding the shape
    shape_attr: str = ""
    #: the dims of each of the boundary's own saved arrays
    own_dims: tuple = ()

    def __init__(self, disc_dims: dict):
        #: dims of each ``state_<name>`` array of a saved cell: every array the simulation saves
        #: (``STATE_ARRAYS``) but the radius, the discs' ``disc_dims`` and the boundary's own
        saved = self.simulation_class().STATE_ARRAYS
        self.state_dims = {**disc_dims, **{name: self.own_dims for name in saved
                                           if name not in disc_dims and name != "radius"}}

    def __repr__(self) -> str:
        return f"<boundary {self.name}>"

    def __reduce__(self):
        # one object per boundary: a pickled (or copied) specimen or cell gets the same object back
        return by_name, (self.name,)

    # -- specimens ------------------------------------------------------------------------------------
    def check_discs(self, name: str, n) -> int:
        """``n`` as an int if a specimen of this boundary may have that many discs, else ``BoundsError``."""
        raise NotImplementedError

    def new_shape(self, width: float, height: float) -> np.ndarray:
        """The shape of a new ``width x height`` specimen from the origin (m)."""
        raise NotImplementedError

    def shape_of(self, specimen) -> np.ndarray:
        """The specimen's shape (m): its attribute :attr:`shape_attr`."""
        return getattr(specimen, self.shape_attr)

    def checked_shape(self, shape) -> np.ndarray:
        """``shape`` as a specimen keeps it, or ``ValueError`` naming what is wrong."""
        return shape

    def specimen(self, cls, pos, radius, shape, info=None):
        """A ``cls`` (``Specimen``) of this boundary with ``shape``."""
        raise NotImplementedError

    def specimen_of(self, cls, sim):
        """A ``cls`` (``Specimen``) of the discs and shape of the running simulation ``sim`` now."""
        raise NotImplementedError

    def draw_centres(self, rng, radius, width: float, height: float) -> np.ndarray:
        """Disc centres (m) drawn uniformly where discs of ``radius`` may lie in a new specimen."""
        raise NotImplementedError

    def relax(self, pos, radius, shape, tol: float, max_iter: int):
        """``core.packing.relax_overlaps`` of ``pos`` in place in the specimen's ``shape``."""
        return relax_overlaps(pos, radius, self.box(shape), tol, max_iter, float(radius.min()), self.cell_of(shape))

    def cell_of(self, shape):
        """The periodic cell ``core.packing.relax_overlaps`` packs in (None: in the box)."""
        return None

    def box(self, shape) -> np.ndarray:
        """``[x_left, x_right, y_bottom, y_top]`` (m): the rectangle a picture of ``shape`` draws (the
        ``wall_pos`` of snapshots)."""
        raise NotImplementedError

    def settled(self, pos, shape) -> np.ndarray:
        """The centres as a specimen keeps them (the periodic cell wraps them into itself)."""
        return pos

    def area(self, shape) -> float:
        """The area (m^2 of the plane) the shape bounds."""
        raise NotImplementedError

    def build_pairs(self, pos, radius, skin: float, shape, out_i, out_j) -> int:
        """The pairs closer than ``skin`` into ``out_i``, ``out_j``; their count (``core.neighbours``)."""
        raise NotImplementedError

    def library_name(self, n: int, e0: float, seed: int) -> str:
        """The file name of a random-assembly specimen in the library."""
        raise NotImplementedError

    def specimen_data(self, shape) -> tuple[dict, dict]:
        """``(variables, attrs)`` of the shape in a specimen file (``Specimen.to_dataset``)."""
        raise NotImplementedError

    def shape_in(self, ds) -> np.ndarray:
        """The shape a specimen file (``Specimen.to_dataset``) holds: its variable :attr:`shape_attr`,
        the name :meth:`specimen_data` writes it under."""
        return ds[self.shape_attr].values.copy()

    # -- the cell -------------------------------------------------------------------------------------
    def simulation_class(self):
        """The core's simulation of this boundary (``core.Simulation`` or ``core.PeriodicSimulation``)."""
        raise NotImplementedError

    def geometry(self, shape, radius):
        """The initial geometry (``cell.measurements.Geometry``) of a specimen of ``shape``: its :meth:`box`."""
        from ..cell.measurements import Geometry
        return Geometry.of(self.box(shape), radius)

    def measurements(self, sim, material, geometry, n_angle_bins: int):
        """What the cell measures: stresses, strains, void ratio (``cell.measurements``)."""
        raise NotImplementedError

    def servo(self, fidelity, material, d_mean: float, measure):
        """How a stress target actuates the boundary (``cell.servo.WallServo`` or its periodic form)."""
        raise NotImplementedError

    # -- result files ---------------------------------------------------------------------------------
    def initial_attrs(self, shape) -> dict:
        """The result attrs of the specimen's shape as the cell received it."""
        raise NotImplementedError

    def initial_shape(self, attrs) -> np.ndarray:
        """The shape of :meth:`initial_attrs` back from a file's attrs."""
        raise NotImplementedError

    def check_initial_attrs(self, attrs) -> None:
        """Refuse (``validation.Bad``) a file whose :meth:`initial_attrs` cannot be read."""
        raise NotImplementedError

    def check_state(self, s: dict, radius, solid: float, step: float) -> None:
        """Refuse (``validation.Bad``) the boundary's own saved ``state_*`` arrays of ``s`` where the step
        kernel cannot run on them (discs of ``radius`` m, ``solid`` their area, m^2; ``step`` the fastest
        speed a step resolves, m/s)."""
        raise NotImplementedError

    def saved_pairs(self, s: dict, radius, reach: float, out_i, out_j) -> int:
        """:meth:`build_pairs` on the saved state ``s`` (checked already)."""
        raise NotImplementedError

    # -- pictures -------------------------------------------------------------------------------------
    def drawn_pairs(self, x, y, ci, cj, box) -> np.ndarray:
        """Which contacts ``(ci, cj)`` between pictured centres ``x, y`` a picture draws as a straight line
        inside its ``box`` ``[x_left, x_right, y_bottom, y_top]`` (m)."""
        return np.ones(len(ci), dtype=bool)


def by_name(name: str) -> Boundary:
    """The boundary called ``name`` (``dem_lab.boundary.BY_NAME``)."""
    from . import BY_NAME  # the package imports this module
    return BY_NAME[name]
