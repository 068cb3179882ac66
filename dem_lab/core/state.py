"""Disc assembly state as a struct of arrays, with validation of user input.

Per disc (``N`` discs): position ``pos (N, 2)`` m, velocity ``vel (N, 2)`` m/s (leap-frog
half-step value), spin ``omega (N,)`` rad/s, radius ``radius (N,)`` m. Walls:
``wall_pos (4,)`` m and ``wall_vel (4,)`` m/s. Contact table: Verlet pairs ``pair_i``,
``pair_j`` with tangential spring history ``pair_fs`` (N) and last normal/tangential forces,
capacity-limited (see ``neighbours``); per disc-wall history ``wall_fs (N, 4)``.

The step kernel (``stepping.run_steps``) takes these arrays as three tuples whose fields are
named here once: ``DISC_FIELDS`` and ``WALL_FIELDS`` (attributes of a ``Simulation``) and
``CONTACT_FIELDS`` (attributes of its :class:`ContactTable`).
"""

from __future__ import annotations

import math
import operator

import numpy as np

from .walls import WALL_AXIS, WALL_SIDE, check_walls

DISC_FIELDS = ("pos", "vel", "omega", "radius", "inv_mass", "inv_inertia", "pos_ref", "force", "torque")
WALL_FIELDS = ("wall_pos", "wall_vel", "wall_axis", "wall_side", "wall_load", "wall_shear", "wall_contacts",
               "wall_load_mean")
CONTACT_FIELDS = ("pair_i", "pair_j", "pair_fs", "pair_fn", "pair_ft", "n_pairs", "wall_fs", "wall_fn", "wall_ft")
PAIR_FIELDS = ("pair_i", "pair_j", "pair_fs", "pair_fn", "pair_ft")
WALL_HISTORY_FIELDS = ("wall_fs", "wall_fn", "wall_ft")

#: ``discs_of(sim)``, ``walls_of(sim)``, ``contacts_of(sim.contacts)``: the kernel's tuples of these fields
discs_of = operator.attrgetter(*DISC_FIELDS)
walls_of = operator.attrgetter(*WALL_FIELDS)
contacts_of = operator.attrgetter(*CONTACT_FIELDS)


def check_discs(pos, radius) -> tuple[np.ndarray, np.ndarray]:
    """Validate disc positions and radii; return them as contiguous float64 arrays."""
    pos = np.ascontiguousarray(pos, dtype=np.float64)
    radius = np.ascontiguousarray(radius, dtype=np.float64)
    if radius.ndim != 1 or radius.size == 0:
        raise ValueError(f"no particles: radius has shape {radius.shape}, need (N,) with N >= 1")
    if pos.shape != (radius.size, 2):
        raise ValueError(f"pos has shape {pos.shape}, need ({radius.size}, 2) to match radius")
    bad = np.flatnonzero(~np.isfinite(radius) | (radius <= 0.0))
    if bad.size:
        raise ValueError(f"radius[{bad[0]}] = {float(radius[bad[0]])!r} m: radii must be finite and > 0")
    bad = np.flatnonzero(~np.all(np.isfinite(pos), axis=1))
    if bad.size:
        raise ValueError(f"pos[{bad[0]}] = {pos[bad[0]].tolist()!r} m: positions must be finite")
    if radius.size > 1:  # coincident centres have no contact normal (the force would be 0 / 0)
        order = np.lexsort((pos[:, 1], pos[:, 0]))
        same = np.flatnonzero(np.all(pos[order[1:]] == pos[order[:-1]], axis=1))
        if same.size:
            i, j = sorted((int(order[same[0]]), int(order[same[0] + 1])))
            raise ValueError(f"pos[{i}] = pos[{j}] = {pos[i].tolist()!r} m: discs must not have the same centre")
    return pos, radius


def check_inside(pos, radius, wall_pos) -> None:
    """Raise if a disc centre lies outside the rectangle bounded by the walls."""
    check_walls(wall_pos)
    for w in range(4):
        outside = WALL_SIDE[w] * (pos[:, WALL_AXIS[w]] - wall_pos[w]) < 0.0
        if outside.any():
            i = int(np.flatnonzero(outside)[0])
            raise ValueError(
                f"disc {i} at {pos[i].tolist()} m lies outside the walls {list(map(float, wall_pos))} m"
            )


def disc_mass(radius, density: float, thickness: float, mass_scale: float = 1.0):
    """Mass (kg) and moment of inertia (kg m^2) of discs: ``m = rho pi r^2 t``, ``I = m r^2 / 2``."""
    m = mass_scale * density * math.pi * radius**2 * thickness
    return m, 0.5 * m * radius**2


class ContactTable:
    """Fixed-capacity Verlet pair table with tangential history; grown by :meth:`grow`."""

    def __init__(self, n_particles: int, capacity: int | None = None):
        capacity = int(capacity or max(16, 4 * n_particles))
        self.pair_i = np.zeros(capacity, dtype=np.int64)
        self.pair_j = np.zeros(capacity, dtype=np.int64)
        self.pair_fs = np.zeros(capacity)
        self.pair_fn = np.zeros(capacity)
        self.pair_ft = np.zeros(capacity)
        self.n_pairs = np.zeros(1, dtype=np.int64)
        self.wall_fs = np.zeros((n_particles, 4))
        self.wall_fn = np.zeros((n_particles, 4))
        self.wall_ft = np.zeros((n_particles, 4))

    @property
    def capacity(self) -> int:
        return self.pair_i.size

    def grow(self, needed: int) -> None:
        """Enlarge capacity to at least ``1.25 * needed``, keeping the stored pairs."""
        new_cap = max(int(1.25 * needed) + 16, self.capacity)
        for name in PAIR_FIELDS:
            old = getattr(self, name)
            new = np.zeros(new_cap, dtype=old.dtype)
            new[: old.size] = old
            setattr(self, name, new)

    def arrays(self) -> dict:
        """The stored part of the table, for saving."""
        k = int(self.n_pairs[0])
        out = {name: getattr(self, name)[:k].copy() for name in PAIR_FIELDS}
        out.update({name: getattr(self, name).copy() for name in WALL_HISTORY_FIELDS})
        return out

    @classmethod
    def from_arrays(cls, n_particles: int, arrays: dict) -> ContactTable:
        k = len(arrays["pair_i"])
        table = cls(n_particles, capacity=max(16, int(1.25 * k) + 16, 4 * n_particles))
        for name in PAIR_FIELDS:
            getattr(table, name)[:k] = arrays[name]
        for name in WALL_HISTORY_FIELDS:
            getattr(table, name)[:] = arrays[name]
        table.n_pairs[0] = k
        return table
