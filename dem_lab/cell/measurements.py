"""What a cell measures on its specimen: stresses, strains, void ratio, the contact network.

:class:`CellMeasurements` is a read-only view of a running :class:`~dem_lab.core.Simulation`
with the specimen's initial geometry (axes: axial = vertical ``y``, ``sigma1``, ``eps1``; lateral
= horizontal ``x``, ``sigma3``, ``eps3``; compression positive; docs/physics.md):

* wall stresses (kPa) = mean load of the two walls of an axis / (current wall length x
  thickness), averaged over the last servo interval or of the last step; the elastic wall
  stresses count the wall contact springs alone (the servo's reading);
* contact stresses (kPa) from the Love-Weber average (``core.measure``);
* strains ``eps = (L0 - L) / L0`` per axis and the 2D void ratio ``e = A / A_solid - 1``;
* Yade's unbalanced force ratio: mean ``|F_net|`` over discs / mean contact normal force;
* the inertial number ``I = eps_dot d_mean sqrt(rho / p)`` (GDR MiDi 2004).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.measure import NetworkSums, network_sums, unbalanced_force_sum, wall_overlap_sums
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
    def of(cls, wall_pos, radius) -> Geometry:
        w = np.asarray(wall_pos, dtype=float)
        return cls(float(w[RIGHT] - w[LEFT]), float(w[TOP] - w[BOTTOM]), float(np.sum(np.pi * radius**2)),
                   float(2.0 * np.mean(radius)))


class CellMeasurements:
    """Measurements of ``sim`` (module docstring) for a slab of ``material``; ``n_angle_bins``
    orientation bins for the contact network."""

    def __init__(self, sim, material, geometry: Geometry, n_angle_bins: int):
        self.sim = sim
        self.material = material
        self.geometry = geometry
        self.n_angle_bins = n_angle_bins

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

    def wall_stresses(self, instantaneous: bool = False):
        """``(sigma1, sigma3)`` (kPa) from the wall loads averaged over the last servo interval
        (or of the last step, to compare with the contact stress of that step)."""
        load = self.sim.wall_load if instantaneous else self.sim.wall_load_mean
        s1, s3 = servo.wall_stresses(load, self.sim.wall_pos, self.material.thickness)
        return s1 / 1e3, s3 / 1e3

    def network(self) -> NetworkSums:
        """The sums over the contact network (``core.measure.network_sums``)."""
        return network_sums(self.sim, self.material.mu_pp, self.n_angle_bins)

    def contact_stresses(self, network: NetworkSums | None = None):
        """``(sigma1, sigma3)`` in kPa from the Love-Weber average (``core.measure``)."""
        lw = (self.network() if network is None else network).love_weber
        w = self.sim.wall_pos
        area_t = (w[RIGHT] - w[LEFT]) * (w[TOP] - w[BOTTOM]) * self.material.thickness
        return -lw[3] / area_t / 1e3, -lw[0] / area_t / 1e3

    def strains(self):
        """``(eps1, eps3)``: axial and lateral strain from the initial box, compression positive."""
        w, g = self.sim.wall_pos, self.geometry
        eps1 = (g.height0 - (w[TOP] - w[BOTTOM])) / g.height0
        eps3 = (g.width0 - (w[RIGHT] - w[LEFT])) / g.width0
        return eps1, eps3

    def void_ratio(self) -> float:
        """2D void ratio ``e = (box area) / (disc area) - 1``."""
        w = self.sim.wall_pos
        return (w[RIGHT] - w[LEFT]) * (w[TOP] - w[BOTTOM]) / self.geometry.solid_area - 1.0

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
        """``I = eps_dot d_mean sqrt(rho / p)`` of the faster-moving axis at mean stress ``p`` (kPa)."""
        sim = self.sim
        w, v = sim.wall_pos, sim.wall_vel
        width, height = w[RIGHT] - w[LEFT], w[TOP] - w[BOTTOM]
        rate = max(abs(v[BOTTOM] - v[TOP]) / height, abs(v[LEFT] - v[RIGHT]) / width)
        rho = sim.mass_scale * self.material.density
        return rate * self.geometry.d_mean * math.sqrt(rho / (p_kpa * 1e3)) if p_kpa > 0 else math.nan

    def max_overlap(self) -> float:
        """Largest particle-particle overlap divided by the smaller radius."""
        sim, c = self.sim, self.sim.contacts
        act = sim.active_pairs()
        if act.size == 0:
            return 0.0
        i, j = c.pair_i[act], c.pair_j[act]
        dist = np.linalg.norm(sim.pos[j] - sim.pos[i], axis=1)
        return float(np.max((sim.radius[i] + sim.radius[j] - dist) / np.minimum(sim.radius[i], sim.radius[j])))
