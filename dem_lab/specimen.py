"""Specimens: the seed paper's bidisperse disc assembly, scaled versions, and a disk library.

Seed section 3.2: 5443 discs of 5 and 9 mm diameter mixed 3:2 by area, generated randomly in a
60 cm x 30 cm box bounded by four rigid walls, initial void ratio 0.262 (2D void ratio
``e = (A_box - A_solid) / A_solid``). Those three numbers are not exactly consistent: 5443
discs of that grading have a solid area of 0.1477 m^2 and need a 0.1864 m^2 box (61.1 x 30.5
cm) for e = 0.262. dem-lab keeps the disc count, the grading and the void ratio and sizes the
box (height = 2 x width, the long side vertical and loaded as sigma_1); see docs/physics.md.

Generation protocol (version ``PROTOCOL``), reproducible from ``(n, seed)``:

1. disc classes: ``n_large = round(n / (1 + r))`` with ``r = (0.6 / 0.4) (9/5)^2`` (3:2 by
   area), the rest small; sizes are shuffled with ``numpy.random.default_rng(seed)``;
2. the box is sized for the target void ratio ``e0`` at aspect ratio 2;
3. centres are drawn uniformly in the box (same generator);
4. overlaps are removed by a frictionless Jacobi relaxation (``core.packing``) until the largest
   overlap is below ``1e-4`` of the smallest radius. No stress is applied: the specimen is a
   random, not yet loaded assembly (docs/physics.md, "Specimen": how the specimen is made decides
   whether anything collapses). A draw that does not relax (small specimens can jam against the walls)
   is replaced by new centres from the same generator, up to ``attempts`` draws in all;
5. the discs are numbered in spatial order (``core.neighbours.spatial_order``: rows of height
   ``2 r_max`` bottom to top, ``x`` within a row), so that neighbours are close in memory; the
   step kernels run faster, the physics does not depend on the numbering.

Version ``random-jacobi-v1`` was steps 1-4 with one draw, the random numbering and the kernels
compiled without ``core.jit.FASTMATH``: the same procedure, so the same statistics, but not the
same assemblies bit for bit.

Periodic specimens (``boundary="periodic"``, version ``PERIODIC_PROTOCOL``) follow the same steps
in a doubly periodic cell (``core.periodic``) instead of the box: the same radii drawn from the same
generator, a rectangular cell ``diag(L_x, L_y)`` sized for ``e0`` (square by default,
``PERIODIC_ASPECT``: no platens, so no end restraint to keep away from the middle), centres drawn
uniformly in it, the Jacobi relaxation by minimum image (no walls), the centres wrapped into the cell
(``periodic.wrapped``), then the same numbering. Like the walled specimen it is sized for ``e0``, not
compressed to it: the relaxation keeps the cell and the void ratio; the cell's velocity gradient
first moves in the triaxial cell's stages. The cell must be at least ``periodic.MIN_CELLS`` pair
reaches wide (``bounds.PERIODIC_DISCS_MIN``, docs/limits.md).

The library caches each generated specimen as netCDF under ``$DEM_LAB_SPECIMENS`` (default
``~/.cache/dem-lab/specimens``) so each is generated once; a periodic specimen's file name says
``periodic`` (the walled names are those they always were).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from . import boundary as boundaries
from . import bounds
from .atomic import replacing
from .core.neighbours import spatial_order

PROTOCOL = boundaries.WALLS.protocol
PERIODIC_PROTOCOL = boundaries.PERIODIC.protocol
BOUNDARIES = boundaries.NAMES
PERIODIC_ASPECT = boundaries.PERIODIC.aspect  # L_y / L_x of a periodic specimen's cell
D_SMALL = 5e-3   # m, seed section 3.2
D_LARGE = 9e-3   # m
AREA_FRACTION_SMALL = 0.6  # 3:2 by area
PAPER_N = 5443
PAPER_E0 = 0.262


def check_boundary(name: str, boundary) -> str:
    """``boundary`` if it is one of :data:`BOUNDARIES`, else :class:`~dem_lab.bounds.InputError` naming ``name``."""
    return boundaries.named(name, boundary).name


def _check_recipe(n, seed, e0, boundary="walls") -> tuple[int, int, float]:
    """``(n, seed, e0)`` typed and in their bounds (docs/limits.md), or :class:`~dem_lab.bounds.BoundsError`."""
    n = boundaries.named("boundary", boundary).check_discs("n", n)
    return n, bounds.SEED.check("seed", seed), bounds.E0.check("e0", e0)


def _library_dir() -> Path:
    return Path(os.environ.get("DEM_LAB_SPECIMENS", Path.home() / ".cache" / "dem-lab" / "specimens"))


@dataclass
class Specimen:
    """A generated disc assembly between four walls or in a periodic cell, ready to go into a cell.

    ``pos`` (N, 2) m, ``radius`` (N,) m; between walls ``wall_pos`` ``[x_left, x_right, y_bottom,
    y_top]`` m, in a periodic cell ``cell``, its shape (2 x 2, the edge vectors as columns, m;
    ``core.periodic``) and ``wall_pos`` None. ``info`` holds the provenance (protocol, seed, targets,
    generation time and measurements).
    """

    pos: np.ndarray
    radius: np.ndarray
    wall_pos: np.ndarray | None
    info: dict = field(default_factory=dict)
    cell: np.ndarray | None = None

    def __post_init__(self):
        given = [kind for kind in boundaries.BY_NAME.values() if getattr(self, kind.shape_attr) is not None]
        if len(given) != 1:
            raise ValueError("a Specimen needs either wall_pos (walls) or cell (a periodic cell's shape, m), not "
                             f"{'both' if given else 'neither'}")
        self._bounded_by = kind = given[0]
        setattr(self, kind.shape_attr, kind.checked_shape(getattr(self, kind.shape_attr)))

    @property
    def bounded_by(self) -> boundaries.Boundary:
        """What bounds the discs (``dem_lab.boundary``): the walls or the periodic cell."""
        return self._bounded_by

    @property
    def boundary(self) -> str:
        """``"walls"`` or ``"periodic"``: the name of :attr:`bounded_by`."""
        return self.bounded_by.name

    @property
    def shape(self) -> np.ndarray:
        """The boundary's shape (m): ``wall_pos`` between walls, ``cell`` in a periodic cell."""
        return self.bounded_by.shape_of(self)

    @property
    def area(self) -> float:
        """Area (m^2 of the plane) of the box or of the periodic cell."""
        return self.bounded_by.area(self.shape)

    @property
    def n(self) -> int:
        return int(self.radius.size)

    @property
    def solid_area(self) -> float:
        """Total disc area (m^2 per unit thickness)."""
        return float(np.sum(math.pi * self.radius**2))

    @property
    def void_ratio(self) -> float:
        """2D void ratio ``(A_box - A_solid) / A_solid`` (``A_box`` the periodic cell's area ``det h``)."""
        return self.area / self.solid_area - 1.0

    @property
    def mean_radius(self) -> float:
        """``R_m`` of Eq. 4: the mean of the distinct disc radii (3.5 mm for the paper's grading).

        The seed's P_s -> sigma_s numbers (5, 10, 20 N -> 65, 130, 260 kPa at e = 0.262) are
        reproduced with this definition, not with a number- or area-weighted mean.
        """
        return float(np.mean(np.unique(np.round(self.radius, 12))))

    def coordination(self, gap_tol: float = 1e-6) -> float:
        """Contacts per disc counting pairs closer than ``gap_tol`` x smallest radius (no walls; in a
        periodic cell by minimum image)."""
        skin = gap_tol * float(self.radius.min())
        cap = 8 * self.n
        pi, pj = np.empty(cap, np.int64), np.empty(cap, np.int64)
        k = self.bounded_by.build_pairs(self.pos, self.radius, skin, self.shape, pi, pj)
        return 2.0 * k / self.n

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def generate(cls, n: int = PAPER_N, seed: int = 0, e0: float = PAPER_E0, aspect: float | None = None,
                 d_small: float = D_SMALL, d_large: float = D_LARGE,
                 area_fraction_small: float = AREA_FRACTION_SMALL, tol: float = 1e-4,
                 max_iter: int = 200_000, attempts: int = 5, boundary: str = "walls") -> Specimen:
        """Generate a specimen by the protocol of the module docstring (no cache): between walls
        (``boundary="walls"``, aspect 2 by default) or in a periodic cell (``"periodic"``, aspect
        ``PERIODIC_ASPECT`` by default); ``aspect`` is height / width."""
        n, seed, e0 = _check_recipe(n, seed, e0, boundary)
        kind = boundaries.named("boundary", boundary)
        if aspect is None:
            aspect = kind.aspect
        if not (0.0 < area_fraction_small < 1.0):
            raise ValueError(f"area_fraction_small = {area_fraction_small!r}: must be in (0, 1)")
        if not (d_small > 0 and d_large > 0 and aspect > 0):
            raise ValueError(f"d_small = {d_small!r} m, d_large = {d_large!r} m, aspect = {aspect!r} must be > 0")
        if isinstance(attempts, bool) or int(attempts) != attempts or attempts < 1:
            raise ValueError(f"attempts = {attempts!r}: need an integer number of draws >= 1")
        t0 = time.perf_counter()
        rng = np.random.default_rng(seed)
        ratio = area_fraction_small / (1.0 - area_fraction_small) * (d_large / d_small) ** 2
        n_large = int(round(n / (1.0 + ratio)))
        radius = np.concatenate([np.full(n - n_large, d_small / 2), np.full(n_large, d_large / 2)])
        rng.shuffle(radius)
        solid = float(np.sum(math.pi * radius**2))
        area = (1.0 + e0) * solid
        width = math.sqrt(area / aspect)
        height = aspect * width
        shape = kind.new_shape(width, height)
        draws = 0
        while True:
            draws += 1
            pos = kind.draw_centres(rng, radius, width, height)
            iters, worst = kind.relax(pos, radius, shape, tol, max_iter)
            if worst < tol:
                break
            if draws == attempts:
                    raise RuntimeError(f"specimen generation did not converge in {attempts} draws: max overlap / "
                                   f"r_min = {worst:.3g} after {iters} iterations of the last (n = {n}, seed = "
                                   f"{seed}, e0 = {e0})")
        pos = kind.settled(pos, shape)
        order = spatial_order(pos, radius)
        spec = kind.specimen(cls, pos[order], radius[order], shape)
        spec.info = {
            "protocol": kind.protocol, "seed": int(seed), "n": int(n),
            "e0_target": float(e0),
            "aspect": float(aspect), "d_small_m": float(d_small), "d_large_m": float(d_large),
            "area_fraction_small": float(area_fraction_small), "relax_tol": float(tol),
            "relax_iterations": int(iters), "draws": draws, "generation_seconds": time.perf_counter() - t0,
            "void_ratio": float(spec.void_ratio), "coordination": float(spec.coordination()),
        }
        spec.info.update(kind.specimen_data(shape)[1])   # a periodic specimen's info names it, as its file does
        return spec

    @classmethod
    def paper(cls, n: int = PAPER_N, seed: int = 0, e0: float = PAPER_E0, cache: bool = True,
              boundary: str = "walls", preparation: str = "random", compaction_friction_deg: float | None = None,
              compaction_P_s: float | None = None) -> Specimen:
        """The seed's specimen (or a scaled version with ``n`` discs), from the library if cached;
        ``boundary="periodic"`` for the periodic one (module docstring).

        ``preparation`` (``dem_lab.preparation``, docs/physics.md "Preparation"): ``"random"`` (the
        default, the assembly of :meth:`generate`), ``"friction"`` (compacted to ``e0`` with the particle
        friction ``compaction_friction_deg``, 36 deg by default) or ``"moist"`` (compacted to ``e0`` with
        the adhesion ``compaction_P_s`` N, 20 N by default, at Table I friction unless given)."""
        from . import preparation as prep

        n, seed, e0 = _check_recipe(n, seed, e0, boundary)
        prep.check_preparation("preparation", preparation)
        if preparation != "random":
            friction, p_s = prep.compaction_settings(preparation, compaction_friction_deg, compaction_P_s)
            name = prep.library_name(n, seed, e0, boundary, preparation, friction, p_s)
        elif compaction_friction_deg is not None or compaction_P_s is not None:
            raise ValueError("compaction_friction_deg / compaction_P_s apply to preparation 'friction' or 'moist', "
                             "not 'random'")
        else:
            name = boundaries.named("boundary", boundary).library_name(n, e0, seed)

        def make():
            if preparation == "random":
                return cls.generate(n=n, seed=seed, e0=e0, boundary=boundary)
            return prep.prepared(n, seed, e0, boundary, preparation, friction, p_s)
        if not cache:
            return make()
        path = _library_dir() / name
        if path.exists():
            return cls.load(path)
        spec = make()
        path.parent.mkdir(parents=True, exist_ok=True)
        spec.save(path)
        return spec

    # -- files --------------------------------------------------------------------------------
    def to_dataset(self) -> xr.Dataset:
        """The specimen as a Dataset: centres and radii, the walls (``wall_pos``) or the periodic cell's
        shape (``cell``, with the attr ``boundary = "periodic"``), and ``info`` as ``specimen_*`` attrs."""
        data = {
            "x": ("particle", self.pos[:, 0], {"units": "m", "long_name": "disc centre x"}),
            "y": ("particle", self.pos[:, 1], {"units": "m", "long_name": "disc centre y"}),
            "radius": ("particle", self.radius, {"units": "m", "long_name": "disc radius"}),
        }
        attrs = {f"specimen_{k}": v for k, v in self.info.items()}
        shape_vars, shape_attrs = self.bounded_by.specimen_data(self.shape)
        data.update(shape_vars)
        attrs.update(shape_attrs)
        return xr.Dataset(data, attrs=attrs)

    @classmethod
    def from_dataset(cls, ds: xr.Dataset) -> Specimen:
        """The specimen of :meth:`to_dataset` (a file without ``boundary`` is a walled specimen)."""
        pos = np.column_stack([ds["x"].values, ds["y"].values])
        info = {k[len("specimen_"):]: v for k, v in ds.attrs.items() if k.startswith("specimen_")}
        for k, v in info.items():
            if isinstance(v, np.generic):
                info[k] = v.item()
        kind = boundaries.of_file(ds.attrs)
        return kind.specimen(cls, pos, ds["radius"].values.copy(), kind.shape_in(ds), info)

    def save(self, path) -> None:
        """Write to netCDF atomically (temporary file, then rename)."""
        with replacing(path) as tmp:
            self.to_dataset().to_netcdf(tmp, engine="netcdf4")

    @classmethod
    def load(cls, path) -> Specimen:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            return cls.from_dataset(ds.load())
