"""What a cell measures on its specimen: stresses, strains, void ratio, the contact network.

:class:`CellMeasurements` is a read-only view of a running :class:`~dem_lab.core.Simulation`
with the specimen's initial geometry, the interface each boundary's measurements implement
(``dem_lab.boundary``: ``Boundary.measurements``). :class:`WallMeasurements` measures between walls
(axes: axial = vertical ``y``, ``sigma1``, ``eps1``; lateral = horizontal ``x``, ``sigma3``, ``eps3``;
compression positive; docs/physics.md):

* wall stresses (kPa) = mean load of the two walls of an axis / (current wall length x
  thickness), averaged over the last servo interval or of the last step; the elastic wall
  stresses count the wall contact springs alone (the servo's reading);
* contact stresses (kPa) from the Love-Weber average (``core.measure``);
* strains ``eps = (L0 - L) / L0`` per axis and the 2D void ratio ``e = A / A_solid - 1``;
* Yade's unbalanced force ratio: mean ``|F_net|`` over discs / mean contact normal force;
* the inertial number ``I = eps_dot d_mean sqrt(rho / p)`` (GDR MiDi 2004).

:class:`PeriodicMeasurements` measures a periodic cell (``core.PeriodicSimulation``; docs/physics.md,
"Periodic cell") under the same names: no walls, so the cell's stress is the Love-Weber average over
the cell, the servo reads its elastic part, and the strains and void ratio come from the cell's shape.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..boundary import PERIODIC
from ..core import periodic
from ..core.measure import (
    NetworkSums,
    cell_frame,
    elastic_cell_sums,
    network_sums,
    unbalanced_force_sum,
    wall_overlap_sums,
)
from ..core.walls import BOTTOM, LEFT, RIGHT, TOP
from . import servo


@dataclass(frozen=True)
class Geometry:
    """The specimen's initial box and its solid: ``width0``, ``height0`` (m), ``solid_area``
    (m^2 of discs) and ``d_mean`` (m, mean diameter)."""

    width0: float
    height0: float
    solid_area: float
    d_mean: float

    @classmethod
    def of(cls, box, radius) -> Geometry:
        """The geometry of a specimen in the rectangle ``box`` ``[x_left, x_right, y_bottom, y_top]`` (m: the
        walls, or a periodic cell's ``Boundary.box``)."""
        w = np.asarray(box, dtype=float)
        return cls(float(w[RIGHT] - w[LEFT]), float(w[TOP] - w[BOTTOM]), float(np.sum(np.pi * radius**2)),
                   float(2.0 * np.mean(radius)))


class CellMeasurements:
    """What every boundary's measurements share (module docstring): the contact network, the Love-Weber
    stress over :meth:`area`, the void ratio, the unbalanced force, the inertial number and the largest
    overlap of ``sim`` for a slab of ``material``, with ``n_angle_bins`` orientation bins. Each boundary
    (``dem_lab.boundary``) has its subclass: :class:`WallMeasurements`, :class:`PeriodicMeasurements`."""

    def __init__(self, sim, material, geometry: Geometry, n_angle_bins: int):
        self.sim = sim
        self.material = material
        self.geometry = geometry
        self.n_angle_bins = n_angle_bins

    # -- what each boundary measures its own way ------------------------------------------------------
    def stresses(self, instantaneous: bool = False):
        """``(sigma1, sigma3)`` (kPa) the records hold: the boundary's stress measure."""
        raise NotImplementedError

    def servo_stresses(self):
        """``(sigma1, sigma3)`` (kPa) the servo reads."""
        raise NotImplementedError

    def axial_rest_gap(self) -> float:
        """The axial stress (kPa) that is not yet at rest (``equilibrium.at_equilibrium``)."""
        raise NotImplementedError

    def box(self) -> np.ndarray:
        """``[x_left, x_right, y_bottom, y_top]`` (m): the rectangle pictures and snapshots show."""
        raise NotImplementedError

    def pictured_positions(self) -> np.ndarray:
        """The disc centres (m) as pictures and snapshots show them."""
        raise NotImplementedError

    def area(self) -> float:
        """The specimen's area (m^2 of the slab's plane)."""
        raise NotImplementedError

    def strains(self):
        """``(eps1, eps3)``: axial and lateral strain from the initial geometry, compression positive."""
        raise NotImplementedError

    def strain_rates(self):
        """The magnitudes of the boundary's two strain rates (1/s)."""
        raise NotImplementedError

    def branch_vectors(self, i, j) -> np.ndarray:
        """``x_j - x_i`` (m) of pairs ``(i, j)`` (arrays of indices)."""
        return self.sim.pos[j] - self.sim.pos[i]

    # -- shared -----------------------------------------------------------------------------------------
    def network(self) -> NetworkSums:
        """The sums over the contact network (``core.measure.network_sums``)."""
        return network_sums(self.sim, self.n_angle_bins)

    def love_weber_stresses(self, lw):
        """``(sigma1, sigma3)`` in kPa of the Love-Weber sums ``lw = [xx, xy, yx, yy]`` (N m, tension
        positive, ``core.measure``) over the specimen's volume :meth:`area` x thickness."""
        area_t = self.area() * self.material.thickness
        return -lw[3] / area_t / 1e3, -lw[0] / area_t / 1e3

    def contact_stresses(self, network: NetworkSums | None = None):
        """``(sigma1, sigma3)`` in kPa from the Love-Weber average (``core.measure``)."""
        return self.love_weber_stresses((self.network() if network is None else network).love_weber)

    def void_ratio(self) -> float:
        """2D void ratio ``e = (box area) / (disc area) - 1``."""
        return self.area() / self.geometry.solid_area - 1.0

    def unbalanced(self) -> float:
        """Mean ``|F_net|`` over discs / mean normal force of the touching pairs (inf when none)."""
        c = self.sim.contacts
        k = int(c.n_pairs[0])
        fn = c.pair_fn[:k]
        n_touching = int(np.count_nonzero(fn))  # N >= 0: non-zero means touching
        if n_touching == 0:
            return math.inf
        return unbalanced_force_sum(self.sim.force) / self.sim.n / (float(fn.sum()) / n_touching)

    def inertial_number(self, p_kpa: float) -> float:
        """``I = eps_dot d_mean sqrt(rho / p)`` of the faster-moving axis (:meth:`strain_rates`) at mean
        stress ``p`` (kPa)."""
        rate = max(self.strain_rates())
        rho = self.sim.mass_scale * self.material.density
        return rate * self.geometry.d_mean * math.sqrt(rho / (p_kpa * 1e3)) if p_kpa > 0 else math.nan

    def max_overlap(self) -> float:
        """Largest particle-particle overlap divided by the smaller radius."""
        sim, c = self.sim, self.sim.contacts
        act = sim.active_pairs()
        if act.size == 0:
            return 0.0
        i, j = c.pair_i[act], c.pair_j[act]
        dist = np.linalg.norm(self.branch_vectors(i, j), axis=1)
        return float(np.max((sim.radius[i] + sim.radius[j] - dist) / np.minimum(sim.radius[i], sim.radius[j])))


class WallMeasurements(CellMeasurements):
    """Measurements between four walls (module docstring): stresses from the wall loads, strains and the
    void ratio from the walls' box."""

    def elastic_wall_stresses(self):
        """``(sigma1, sigma3)`` (kPa) from the wall contact springs alone, ``sum k'_N delta``.

        The servo reads this: a disc hitting a wall gives a dashpot force spike (``eta' v`` is
        far larger than the force a kPa-level stress puts on a disc) that would make the wall
        retreat; at rest the dashpot forces vanish and this equals the wall stress.
        """
        sim = self.sim
        overlaps = wall_overlap_sums(sim.pos, sim.radius, sim.wall_pos, sim.wall_axis, sim.wall_side)
        load = self.material.kn_pw * self.material.thickness * overlaps
        s1, s3 = servo.wall_stresses(load, sim.wall_pos, self.material.thickness)
        return s1 / 1e3, s3 / 1e3

    def servo_stresses(self):
        """``(sigma1, sigma3)`` (kPa) the servo reads: :meth:`elastic_wall_stresses`."""
        return self.elastic_wall_stresses()

    def axial_rest_gap(self) -> float:
        """``|sigma1_contact - sigma1_wall|`` (kPa) at the last step."""
        c1, _ = self.contact_stresses()
        return abs(c1 - self.stresses(instantaneous=True)[0])

    def box(self) -> np.ndarray:
        """``[x_left, x_right, y_bottom, y_top]`` (m): the walls."""
        return self.sim.wall_pos

    def pictured_positions(self) -> np.ndarray:
        return self.sim.pos

    def stresses(self, instantaneous: bool = False):
        """The wall stresses (kPa), from the wall loads averaged over the last servo interval (or of the last
        step, to compare with the contact stress of that step)."""
        load = self.sim.wall_load if instantaneous else self.sim.wall_load_mean
        s1, s3 = servo.wall_stresses(load, self.sim.wall_pos, self.material.thickness)
        return s1 / 1e3, s3 / 1e3

    def area(self) -> float:
        """The box the walls bound (m^2)."""
        w = self.sim.wall_pos
        return (w[RIGHT] - w[LEFT]) * (w[TOP] - w[BOTTOM])

    def strains(self):
        """``eps = (L0 - L) / L0`` of the walls' height (axial) and width (lateral)."""
        w, g = self.sim.wall_pos, self.geometry
        eps1 = (g.height0 - (w[TOP] - w[BOTTOM])) / g.height0
        eps3 = (g.width0 - (w[RIGHT] - w[LEFT])) / g.width0
        return eps1, eps3

    def strain_rates(self):
        """The walls' closing speeds over the box's height and width (1/s)."""
        w, v = self.sim.wall_pos, self.sim.wall_vel
        width, height = w[RIGHT] - w[LEFT], w[TOP] - w[BOTTOM]
        return abs(v[BOTTOM] - v[TOP]) / height, abs(v[LEFT] - v[RIGHT]) / width


class PeriodicMeasurements(CellMeasurements):
    """Measurements of a ``PeriodicSimulation`` (docs/physics.md, "Periodic cell"), the names of
    :class:`CellMeasurements`:

    * the cell's stress (``stresses``, the records' ``sigma1``, ``sigma3``) is the Love-Weber
      average over the cell, ``-(1 / (A t)) sum_c f^c (x) d^c`` (``core.measure``, minimum-image
      branch vectors, ``A = det h``): the same as ``contact_stresses``;
    * the servo reads the same average of the elastic contact forces only (``elastic_cell_sums``:
      springs and ``P_s``, no dashpots), as the walls' servo reads the wall springs;
    * ``eps1 = (h0_yy - h_yy) / h0_yy``, ``eps3 = (h0_xx - h_xx) / h0_xx`` (compression positive, the
      walls' definition with the cell's sides), ``e = det h / A_solid - 1``;
    * the inertial number from the cell's strain rates ``L_xx``, ``L_yy`` (``cell_grad``);
    * overlaps by minimum image.
    """

    def elastic_cell_stresses(self):
        """``(sigma1, sigma3)`` (kPa) of the elastic contact forces, and the touching pairs that reach
        across the cell's edges ``[x, y]`` (``core.measure.elastic_cell_sums``). Kept for the step it was
        taken at (:meth:`cut_pairs`)."""
        sim = self.sim
        c = sim.contacts
        lw, across = elastic_cell_sums(sim.pos, sim.radius, c.pair_i, c.pair_j, c.pair_fs, int(c.n_pairs[0]),
                                       sim.pair_law(), cell_frame(sim))
        self._cut = (sim.step_count, across)
        return self.love_weber_stresses(lw)

    def cut_pairs(self):
        """Touching pairs across the cell's edges ``[x, y]`` at the last servo reading (or now): the
        pairs a wall along each edge would cut (``servo.PeriodicServo`` counts their dashpots)."""
        cut = getattr(self, "_cut", None)
        if cut is None or cut[0] != self.sim.step_count:
            self.elastic_cell_stresses()
        return self._cut[1]

    def servo_stresses(self):
        """The servo's reading: :meth:`elastic_cell_stresses` (kPa)."""
        return self.elastic_cell_stresses()

    def stresses(self, instantaneous: bool = False):
        """The cell's stress (kPa): the Love-Weber average of the last step (no walls, nothing to average
        over a servo interval)."""
        return self.contact_stresses()

    def area(self) -> float:
        """The cell's area ``det h`` (m^2 of the slab's plane)."""
        return self.sim.area

    def axial_rest_gap(self) -> float:
        """``|sigma1 - sigma1_elastic|`` (kPa): the axial stress the contact dashpots carry at the last
        step, which vanishes at rest."""
        return abs(self.contact_stresses()[0] - self.elastic_cell_stresses()[0])

    def box(self) -> np.ndarray:
        """``[0, h_xx, 0, h_yy]`` (m): the rectangle of the cell (``boundary.PERIODIC.box``)."""
        return PERIODIC.box(self.sim.cell_h)

    def pictured_positions(self) -> np.ndarray:
        """The disc centres wrapped into the cell (``periodic.wrapped``)."""
        return periodic.wrapped(self.sim.pos, self.sim.cell_h)

    def strains(self):
        """``(eps1, eps3)`` from the cell's sides ``h_yy``, ``h_xx`` (compression positive)."""
        h, g = self.sim.cell_h, self.geometry
        return (g.height0 - h[1, 1]) / g.height0, (g.width0 - h[0, 0]) / g.width0

    def strain_rates(self):
        """The cell's strain rates ``|L_xx|``, ``|L_yy|`` (``cell_grad``, 1/s)."""
        g = self.sim.cell_grad
        return abs(g[0, 0]), abs(g[1, 1])

    def branch_vectors(self, i, j) -> np.ndarray:
        """The minimum-image ``x_j - x_i`` (m) of pairs ``(i, j)``: overlaps (``max_overlap``) by minimum image."""
        return self.sim.branch_vectors(i, j)
