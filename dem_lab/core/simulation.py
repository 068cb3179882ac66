"""A running DEM simulation: state arrays, material, time step and the stepping loop.

This is the Python face of the core: it validates input, hands its arrays, its contact laws
(``Material.pair_law``, ``Material.wall_law``) and its scalars to the step kernel
:func:`~dem_lab.core.stepping.run_steps`, grows the contact table when the kernel reports an
overflow, and turns kernel status codes into errors that name the step and the disc. :meth:`Simulation.state_dict` and
:meth:`Simulation.from_state` are its whole state, for saving and restoring. It knows nothing of
stress targets or stages (that is ``dem_lab.cell``).
"""

from __future__ import annotations

import math
import time

import numba
import numpy as np

from . import integrator, parallel, periodic, stepping
from .contact_law import PairLaw
from .material import Material
from .state import ContactTable, cells_of, check_discs, check_inside, contacts_of, disc_mass, discs_of, walls_of
from .walls import WALL_AXIS, WALL_SIDE, check_walls

#: arrays of ``state_dict`` besides the contact table's (``Simulation``: the walls'), and its scalars
STATE_ARRAYS = ("pos", "vel", "omega", "radius", "pos_ref", "force", "torque", "wall_pos", "wall_vel", "wall_load",
                "wall_shear", "wall_load_mean", "wall_contacts")
CELL_STATE_ARRAYS = ("pos", "vel", "omega", "radius", "pos_ref", "force", "torque", "cell_h", "cell_grad",
                     "cell_h_ref")
STATE_SCALARS = ("step_count", "time", "rebuilds", "dt", "p_s", "skin", "local_damping", "mass_scale",
                 "needs_build")


def serial_kernel(discs, walls, contacts, params, n_steps, force_rebuild, info):
    """``stepping.run_steps`` on one disc range, on the calling thread."""
    stepping.run_steps(discs, walls, contacts, params, n_steps, force_rebuild, info, 1)


def parallel_kernel(discs, walls, contacts, params, n_steps, force_rebuild, info):
    """``stepping.run_steps`` with one disc range per current Numba thread."""
    stepping.run_steps(discs, walls, contacts, params, n_steps, force_rebuild, info, numba.get_num_threads())


class SimulationError(RuntimeError):
    """A numerical failure (non-finite state, disc escaped); ``step`` and ``particle`` say where."""

    def __init__(self, message: str, step: int, particle: int):
        super().__init__(message)
        self.step = step
        self.particle = particle


def critical_time_step(radius, material: Material, mass_scale: float = 1.0) -> float:
    """Critical time step (s) of the assembly: the smallest single-contact stability limit.

    Evaluates :func:`~dem_lab.core.integrator.single_contact_dt_limit` (exact for one contact,
    dashpot included) for the lightest discs on: particle-particle normal (``m_eff = m/2``),
    particle-particle tangential with rotation (``1/m_eff = 3 (1/m_i + 1/m_j)`` for discs,
    ``I = m r^2 / 2``), particle-platen normal (``m_eff = m``) and tangential (``m/3``).
    Stiffnesses and masses both scale with thickness, so the limit does not depend on it.
    Networks of many contacts lower the limit further; see docs/physics.md for the measured
    safe fraction.
    """
    r_min = float(np.min(radius))
    m, _ = disc_mass(np.array([r_min]), material.density, material.thickness, mass_scale)
    m = float(m[0])
    pair, wall = material.pair_law(), material.wall_law()
    limits = [integrator.single_contact_dt_limit(pair.kn, pair.etan, m / 2.0)]
    if pair.ks > 0:
        limits.append(integrator.single_contact_dt_limit(pair.ks, pair.etas, m / 6.0))
    limits.append(integrator.single_contact_dt_limit(wall.kn, wall.etan, m))
    if wall.ks > 0:
        limits.append(integrator.single_contact_dt_limit(wall.ks, wall.etas, m / 3.0))
    return min(limits)


class Simulation:
    """Discs between four walls, advanced by leap-frog steps.

    Parameters
    ----------
    pos, radius : disc centres (m), shape (N, 2), and radii (m), shape (N,).
    wall_pos : ``[x_left, x_right, y_bottom, y_top]`` (m).
    material : contact material (Table I by default), with the out-of-plane thickness.
    dt : time step (s); default the paper's 2e-7 s. Refused above :func:`critical_time_step`.
    p_s : adhesive force per particle contact (N), seed Eq. 5.
    local_damping : Cundall non-viscous damping coefficient ``alpha`` in [0, 1) (0: paper).
    mass_scale : density scaling factor (>= 1 raises the critical step; quasi-static use only).
    skin : Verlet skin (m); default 0.2 x the smallest radius. The Verlet list holds the pairs within
        ``skin + material.capillary_range`` of touching (``stepping``), so it holds every bridged pair.
    vel, omega : initial velocities (m/s) and spins (rad/s); default zero.
    threads : ``None`` (default) steps on the calling thread (:func:`serial_kernel`); an integer
        uses that many Numba threads (:func:`parallel_kernel`, bit-identical to the serial kernel
        on any thread count) when Numba's threading layer is one the kernel scales on, and the
        calling thread otherwise (``parallel.parallel_layer``, which warns once). With threads,
        each run takes the faster of the two kernels as last timed (``adapt_threads``,
        ``chooser``: ``parallel.KernelChooser``), so that other work on the cores cannot make
        threads slower than one.
    """

    def __init__(self, pos, radius, wall_pos, material: Material | None = None, dt: float = 2e-7,
                 p_s: float = 0.0, local_damping: float = 0.0, mass_scale: float = 1.0,
                 skin: float | None = None, vel=None, omega=None, contacts: ContactTable | None = None,
                 threads: int | None = None):
        self.pos, self.radius = check_discs(pos, radius)
        self.pos = self.pos.copy()
        self._set_boundary(wall_pos)
        self.material = material or Material()
        r_min = float(self.radius.min())
        if self.material.capillary_range > 0.5 * r_min:
            raise ValueError(f"Material.capillary_range = {self.material.capillary_range!r} m exceeds half the "
                             f"smallest disc radius ({0.5 * r_min:.6g} m): a capillary bridge acts across a small gap")
        if not (math.isfinite(mass_scale) and mass_scale > 0):
            raise ValueError(f"mass_scale = {mass_scale!r}: must be finite and > 0")
        self.mass_scale = float(mass_scale)
        n = self.radius.size
        self.mass, self.inertia = disc_mass(self.radius, self.material.density,
                                            self.material.thickness, self.mass_scale)
        self.inv_mass = 1.0 / self.mass
        self.inv_inertia = 1.0 / self.inertia
        self.vel = np.zeros((n, 2)) if vel is None else np.array(vel, dtype=np.float64)
        self.omega = np.zeros(n) if omega is None else np.array(omega, dtype=np.float64)
        if self.vel.shape != (n, 2) or self.omega.shape != (n,):
            raise ValueError(f"vel shape {self.vel.shape} / omega shape {self.omega.shape} must be ({n}, 2) / ({n},)")
        for name, arr in (("vel", self.vel), ("omega", self.omega)):
            bad = np.flatnonzero(~np.isfinite(arr.reshape(n, -1)).all(axis=1))
            if bad.size:
                raise ValueError(f"{name}[{bad[0]}] = {arr[bad[0]].tolist()!r}: initial velocities (m/s) and "
                                 "spins (rad/s) must be finite")
        self.dt_critical = critical_time_step(self.radius, self.material, self.mass_scale)
        self.dt = dt
        self.p_s = p_s
        self.local_damping = local_damping
        self.skin = float(skin) if skin is not None else 0.2 * float(self.radius.min())
        if not (math.isfinite(self.skin) and self.skin > 0):
            raise ValueError(f"skin = {skin!r} m: must be finite and > 0")
        self.contacts = contacts or ContactTable(n)
        self.pos_ref = self.pos.copy()
        #: the Verlet list must be built before the next step (no list yet, or the table grew)
        self.needs_build = contacts is None
        self.force = np.zeros((n, 2))
        self.torque = np.zeros(n)
        self._info = np.zeros(4, dtype=np.int64)
        self.step_count = 0
        self.time = 0.0
        self.rebuilds = 0
        self.threads = threads
        #: with threads, time the parallel kernel against the serial one and run the faster
        #: (``parallel.KernelChooser``); False always runs the parallel kernel
        self.adapt_threads = True
        self.chooser = parallel.KernelChooser()

    #: what bounds the discs (``"walls"`` or ``"periodic"``, :class:`PeriodicSimulation`)
    boundary = "walls"
    #: arrays of :meth:`state_dict` besides the contact table's
    STATE_ARRAYS = STATE_ARRAYS
    #: the kernel's boundary tuple of a simulation (``state.WALL_FIELDS``)
    boundary_of = staticmethod(walls_of)

    def _set_boundary(self, wall_pos) -> None:
        self.wall_pos = np.array(wall_pos, dtype=np.float64)
        check_walls(self.wall_pos)
        check_inside(self.pos, self.radius, self.wall_pos)
        self.wall_vel = np.zeros(4)
        self.wall_axis = WALL_AXIS
        self.wall_side = WALL_SIDE
        self.wall_load = np.zeros(4)
        self.wall_shear = np.zeros(4)
        self.wall_contacts = np.zeros(4, dtype=np.int64)
        self.wall_load_mean = np.zeros(4)  # N, wall loads averaged over the last run() call

    # -- parameters that the cell changes between runs -------------------------------------
    @property
    def dt(self) -> float:
        return self._dt

    @dt.setter
    def dt(self, value: float) -> None:
        if not (math.isfinite(value) and 0.0 < value <= self.dt_critical):
            raise ValueError(
                f"dt = {value!r} s is unstable or invalid: need 0 < dt <= {self.dt_critical:.4g} s "
                "(critical time step of this assembly)"
            )
        self._dt = float(value)

    @property
    def p_s(self) -> float:
        return self._p_s

    @p_s.setter
    def p_s(self, value: float) -> None:
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"P_s = {value!r} N: the adhesive force must be finite and >= 0")
        self._p_s = float(value)

    @property
    def local_damping(self) -> float:
        return self._alpha

    @local_damping.setter
    def local_damping(self, value: float) -> None:
        if not (math.isfinite(value) and 0.0 <= value < 1.0):
            raise ValueError(f"local_damping = {value!r}: must be in [0, 1)")
        self._alpha = float(value)

    @property
    def threads(self) -> int | None:
        return self._threads

    @threads.setter
    def threads(self, value: int | None) -> None:
        self._threads = None if value is None else parallel.check_threads(value)
        self._kernel = None  # chosen at the first run (the threading layer is loaded then)

    @property
    def n(self) -> int:
        return self.radius.size

    @property
    def threading_layer(self) -> str:
        """What the step kernel runs on: ``"serial"`` (the calling thread) or Numba's threading layer."""
        return "serial" if self.kernel() is serial_kernel else parallel.threading_layer()

    # -- stepping ------------------------------------------------------------------------
    def kernel(self):
        """The step kernel of :meth:`run`: :func:`serial_kernel`, or :func:`parallel_kernel` when
        ``threads`` > 1 and the threading layer scales (``parallel.parallel_layer``)."""
        if self._kernel is None:
            use = self._threads is not None and self._threads > 1 and parallel.parallel_layer()
            self._kernel = parallel_kernel if use else serial_kernel
        return self._kernel

    def run(self, n_steps: int) -> int:
        """Advance ``n_steps`` steps with the current wall velocities; return steps done.

        With threads, the faster of the parallel and the serial kernel runs (``adapt_threads``,
        ``parallel.KernelChooser``); both give the same bits."""
        kernel = self._kernel or self.kernel()
        if kernel is serial_kernel:
            return self.run_with(kernel, n_steps)
        with parallel.threads(self._threads):
            if not self.adapt_threads:
                return self.run_with(kernel, n_steps)
            kernel = self.chooser.pick(self, serial_kernel, kernel)
            t0 = time.perf_counter()
            done = self.run_with(kernel, n_steps)
            self.chooser.ran(time.perf_counter() - t0)
            return done

    def run_with(self, kernel, n_steps: int) -> int:
        """:meth:`run` with another step kernel of :func:`serial_kernel`'s signature (a reference
        kernel, for instance); return steps done."""
        done = 0
        while done < n_steps:
            kernel(*self.kernel_args(int(n_steps - done)), self._info)
            done += self.account(*(int(v) for v in self._info))
        return done

    def kernel_args(self, n_steps: int) -> tuple:
        """``(discs, walls, contacts, params, n_steps, force_rebuild)`` of ``stepping.run_steps`` for
        ``n_steps`` steps of this simulation; the laws as plain tuples (``contact_law.PairLaw``)."""
        params = (tuple(self.pair_law()), tuple(self.material.wall_law()), self._dt, self._alpha, self.skin)
        return discs_of(self), self.boundary_of(self), contacts_of(self.contacts), params, n_steps, self.needs_build

    def pair_law(self) -> PairLaw:
        """The particle-particle contact law of this simulation: its material's with its ``p_s``."""
        return self.material.pair_law(self._p_s)

    def account(self, steps: int, status: int, detail: int, rebuilds: int) -> int:
        """Book a kernel call's ``info``; return the steps done.

        Grows the contact table on overflow (the caller runs the remaining steps again) and
        raises :class:`SimulationError` on a non-finite state or an escaped disc.
        """
        self.step_count += steps
        self.time += steps * self._dt
        self.rebuilds += rebuilds
        self.needs_build = False
        if status == stepping.STATUS_OVERFLOW:
            self.contacts.grow(detail)
            self.needs_build = True
        elif status == stepping.STATUS_NONFINITE:
            raise SimulationError(
                f"non-finite state of disc {detail} at step {self.step_count} "
                f"(t = {self.time:.6g} s, dt = {self._dt:.3g} s)", self.step_count, detail)
        elif status == stepping.STATUS_ESCAPED:
            raise SimulationError(
                f"disc {detail} left the cell at step {self.step_count} "
                f"(position {self.pos[detail].tolist()} m, walls {self.wall_pos.tolist()} m)",
                self.step_count, detail)
        elif status == stepping.STATUS_CELL_TOO_SMALL:
            raise SimulationError(self._too_small(), self.step_count, -1)
        return steps

    # -- views of the contact network ----------------------------------------------------------
    def active_pairs(self):
        """Indices into the pair table of pairs in contact (overlap > 0) after the last step (bridged
        pairs across a gap, ``Material.capillary_range``, are not among them)."""
        c = self.contacts
        k = int(c.n_pairs[0])
        i, j = c.pair_i[:k], c.pair_j[:k]
        d = self.pos[j] - self.pos[i]
        touching = np.einsum("ij,ij->i", d, d) < (self.radius[i] + self.radius[j]) ** 2
        return np.flatnonzero(touching)

    def kinetic_energy(self) -> float:
        """Translational plus rotational kinetic energy (J) of the slab."""
        return float(0.5 * np.sum(self.mass[:, None] * self.vel**2) + 0.5 * np.sum(self.inertia * self.omega**2))

    # -- the whole state, for saving and restoring ------------------------------------------------
    def state_dict(self) -> dict:
        """Copies of everything :meth:`from_state` needs to continue bit-identically: the arrays of
        ``STATE_ARRAYS``, the stored part of the contact table (``ContactTable.arrays``) and the
        scalars of ``STATE_SCALARS``. The material is not part of it, nor ``threads`` (a performance
        setting)."""
        out = {name: getattr(self, name).copy() for name in self.STATE_ARRAYS}
        out.update(self.contacts.arrays())
        out.update({name: getattr(self, name) for name in STATE_SCALARS})
        return out

    @classmethod
    def from_state(cls, state: dict, material: Material | None = None, threads: int | None = None) -> Simulation:
        """The simulation :meth:`state_dict` describes, with ``material`` (Table I by default)."""
        n = len(state["radius"])
        table = ContactTable.from_arrays(n, state)
        shape = state["cell_h"] if cls.boundary == "periodic" else state["wall_pos"]
        sim = cls(state["pos"], state["radius"], shape, material, dt=float(state["dt"]),
                  p_s=float(state["p_s"]), local_damping=float(state["local_damping"]),
                  mass_scale=float(state["mass_scale"]), skin=float(state["skin"]), vel=state["vel"],
                  omega=state["omega"], contacts=table, threads=threads)
        for name in cls.STATE_ARRAYS:
            if name not in ("pos", "vel", "omega", "radius"):
                getattr(sim, name)[...] = state[name]
        sim.needs_build = bool(state["needs_build"])
        sim.step_count, sim.time, sim.rebuilds = int(state["step_count"]), float(state["time"]), int(state["rebuilds"])
        return sim


class PeriodicSimulation(Simulation):
    """Discs in a doubly periodic cell (``core.periodic``) that deforms by the velocity gradient
    :attr:`cell_grad` (1/s, a 2 x 2 array the caller sets, zero at first).

    Parameters as :class:`Simulation`, with ``cell`` in place of ``wall_pos``: the cell's edge
    vectors as the columns of a 2 x 2 matrix (m), or the side lengths ``(L_x, L_y)`` of a rectangle.
    ``vel`` is the fluctuation velocity: the velocity less the homogeneous flow ``L x``. The same
    contact law, adhesion and time-step rule (``critical_time_step``) as between walls; the cell
    must stay at least ``periodic.MIN_CELLS`` pair reaches (``2 r_max + skin + capillary_range``) wide.
    """

    boundary = "periodic"
    STATE_ARRAYS = CELL_STATE_ARRAYS
    boundary_of = staticmethod(cells_of)

    def _set_boundary(self, cell) -> None:
        self.cell_h = periodic.check_cell(cell)
        self.cell_grad = np.zeros((2, 2))
        self.cell_h_ref = self.cell_h.copy()

    def __init__(self, pos, radius, cell, material: Material | None = None, **kw):
        super().__init__(pos, radius, cell, material, **kw)
        if min(periodic.cell_widths(self.cell_h)) < periodic.MIN_CELLS * self.reach:
            raise ValueError(self._too_small())

    @property
    def reach(self) -> float:
        """The longest pair reach of the Verlet list, ``2 r_max + skin + capillary_range`` (m; ``stepping``)."""
        return 2.0 * float(self.radius.max()) + self.skin + self.material.capillary_range

    @property
    def area(self) -> float:
        """The cell's area (m^2 of the slab's plane)."""
        return float(np.linalg.det(self.cell_h))

    def _too_small(self) -> str:
        widths = periodic.cell_widths(self.cell_h)
        return (f"periodic cell {self.cell_h.tolist()} m is {min(widths):.4g} m wide at step {self.step_count}: it "
                f"must stay at least {periodic.MIN_CELLS} pair reaches 2 r_max + skin + capillary range = "
                f"{self.reach:.4g} m wide "
                "(more discs make a wider cell)")

    def branch_vectors(self, i, j) -> np.ndarray:
        """The minimum-image branch vectors ``x_j - x_i`` (m) of pairs ``(i, j)`` (arrays of indices)."""
        d = self.pos[j] - self.pos[i]
        return d - np.floor(d @ np.linalg.inv(self.cell_h).T + 0.5) @ self.cell_h.T

    def active_pairs(self):
        c = self.contacts
        k = int(c.n_pairs[0])
        d = self.branch_vectors(c.pair_i[:k], c.pair_j[:k])
        touching = np.einsum("ij,ij->i", d, d) < (self.radius[c.pair_i[:k]] + self.radius[c.pair_j[:k]]) ** 2
        return np.flatnonzero(touching)
