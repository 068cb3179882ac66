"""Checks of a result file before anything uses it: ``TriaxialCell.restore``, the report and the VTK export.

A result file is shared like any other file, so dem-lab reads nothing from one before it has checked
it (docs/limits.md, "Result files"): the format version (:data:`FORMAT_ATTR`), the variables and
attributes each reader needs, the dimensions and dtypes of the arrays against each other (the disc
count, the contact tables, the walls or the periodic cell), finiteness and plausible ranges, and the
JSON attributes. A file that fails is refused with a :class:`RestoreError` naming the file and the
first inconsistency found. The checks run once, when a file is opened; the kernels never see an
array that did not pass them, and they run as fast as before (nothing is checked per step).

Three levels, each including the one before: :func:`check_results` (the per-record variables: what
the report reads), :func:`check_snapshots` (the pictures: what the report's specimen figures and the
VTK export read) and :func:`check_saved` (the restart state: what ``restore`` reads).
"""

from __future__ import annotations

import json
import math
import numbers
from dataclasses import fields

import numpy as np
import xarray as xr

from . import bounds
from .bounds import InputError
from .core import Material
from .core.walls import check_walls

#: the global attribute holding the version of the file layout (docs/limits.md, "Format version")
FORMAT_ATTR = "dem_lab_file_format"
#: the layout this code writes and reads: docs/results.md as of this version
FILE_FORMAT = 1
#: record variables that are finite in every record dem-lab writes (the others may be NaN or inf:
#: a stress ratio before the first compression, the unbalanced force of a specimen without contacts)
FINITE_RECORD_VARS = ("time", "step", "stage_index", "end_of_stage", "sigma1", "sigma3", "p", "q", "eps1", "eps3",
                      "epsv", "e", "P_s")
#: a plausible box or cell: void ratio ``(A_box - A_solid) / A_solid`` in [0, E_MAX] (the discs fit;
#: specimens are made at e0 < 2, bounds.E0); it also bounds the neighbour search's grid of a restored state
E_MAX = 100.0
#: a periodic disc may have crossed the cell's edges this many times (its centre is never wrapped)
REDUCED_MAX = 1000.0
# the dims of each state array in a saved cell are the boundary's (dem_lab.boundary: Boundary.state_dims)
_INT_STATE = ("pair_i", "pair_j", "wall_contacts")
_DIM_SIZES = {"xy": 2, "edge": 2, "wall": 4}


class RestoreError(InputError):
    """A result file dem-lab refuses to read (by ``TriaxialCell.restore``, the report or the VTK
    export): ``path`` and ``reason`` (its first inconsistency), the message ``"<path>: <reason>"``.
    The command line exits 2 (the report: docs/limits.md, "Exit codes")."""

    def __init__(self, path, reason: str):
        super().__init__(f"{path}: {reason}")
        self.path = str(path)
        self.reason = reason


class Bad(Exception):
    """The first inconsistency found; :func:`_refuse` adds the file's name."""


def read_dataset(path, what: str | None = None) -> xr.Dataset:
    """The file at ``path`` loaded into memory and closed; a missing, truncated or non-netCDF file is a
    :class:`RestoreError` naming it (and ``what`` it should have been, e.g. "a saved cell")."""
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            return ds.load()
    except (OSError, ValueError, RuntimeError, KeyError, TypeError) as exc:
        first = f"cannot read {what}: " if what else ""
        raise RestoreError(path, f"{first}{type(exc).__name__}: {exc}") from exc


def check_results(ds: xr.Dataset, path) -> None:
    """Refuse (:class:`RestoreError`) a file whose records the report cannot read as docs/results.md
    describes them: the format version, every per-record variable (those added later, ``ADDED_VARS``,
    may be missing), numeric or text as documented, the finite ones finite, the stage bookkeeping."""
    _refuse(path, _results, ds)


def check_snapshots(ds: xr.Dataset, path) -> None:
    """:func:`check_results` plus the snapshots (pictures of the specimen) when the file has any: one
    disc count for the radii and centres, contact indices within it (-1 padding), walls or cell
    rectangles that do not cross, records that exist."""
    _refuse(path, _results, ds)
    _refuse(path, _snapshots, ds)


def check_saved(ds: xr.Dataset, path) -> dict:
    """:func:`check_snapshots` plus everything ``restore`` reads: the ``state_json`` attribute, the
    attributes of the material, fidelity, suction model and specimen, and the ``state_*`` arrays.
    Returns the parsed ``state_json``."""
    check_snapshots(ds, path)
    return _refuse(path, _saved, ds)


def _refuse(path, check, ds):
    try:
        return check(ds)
    except Bad as exc:
        raise RestoreError(path, str(exc)) from None


# -- small checks ---------------------------------------------------------------------------------------
def _var(ds, name: str, dims: tuple, kind: str = "f"):
    """The values of variable ``name`` after checking its dims and dtype kind (``f`` float, ``i``
    integer, ``n`` any number, ``s`` text)."""
    if name not in ds.variables:
        raise Bad(f"no variable {name}")
    v = ds.variables[name]
    if v.dims != dims:
        raise Bad(f"{name} has dims {v.dims}, need {dims}")
    k = v.dtype.kind
    if v.size == 0:   # netCDF gives an empty text variable (no records or snapshots yet) any dtype
        return v.values
    ok = {"f": k == "f", "i": k in "iu", "n": k in "iuf", "s": k in "OUS"}[kind]
    if not ok:
        want = {"f": "floating point", "i": "integer", "n": "numeric", "s": "text"}[kind]
        raise Bad(f"{name} has dtype {v.dtype}, need {want}")
    return v.values


def finite(name: str, a) -> None:
    bad = np.flatnonzero(~np.isfinite(np.asarray(a, dtype=float)).reshape(-1))
    if bad.size:
        raise Bad(f"{name} is not finite (flat index {bad[0]}: {np.asarray(a).reshape(-1)[bad[0]].item()!r})")


def within(name: str, a, lo: float, hi: float, unit: str = "") -> None:
    a = np.asarray(a).reshape(-1)
    bad = np.flatnonzero(~((a >= lo) & (a <= hi)))
    if bad.size:
        where = f" (flat index {bad[0]})" if a.size > 1 else ""
        raise Bad(f"{name} = {a[bad[0]].item()!r}{unit}{where}: must be in [{lo:g}, {hi:g}]{unit}")


def _number(name: str, v, lo: float = -math.inf, hi: float = math.inf, integer: bool = False, nan: bool = False):
    """A JSON or attribute value that must be a (finite, unless ``nan``) number in ``[lo, hi]``."""
    v = v.item() if isinstance(v, np.generic) else v
    if isinstance(v, bool) or not isinstance(v, numbers.Real) or (integer and not isinstance(v, numbers.Integral)):
        raise Bad(f"{name} = {v!r}: must be {'an integer' if integer else 'a number'}")
    if nan and math.isnan(v):
        return v
    if not (lo <= v <= hi):
        raise Bad(f"{name} = {v!r}: must be a finite number in [{lo:g}, {hi:g}]")
    return v


def json_attr(attrs: dict, name: str):
    if name not in attrs:
        raise Bad(f"no attribute {name}")
    try:
        return json.loads(str(attrs[name]))
    except (json.JSONDecodeError, RecursionError) as exc:
        raise Bad(f"attribute {name} is not valid JSON ({exc})") from None


def _version(attrs: dict) -> None:
    """docs/limits.md, "Format version": no attribute (an older file, or ``cell.results`` written by the
    user) reads as this layout; a newer or unknown version is refused."""
    if FORMAT_ATTR not in attrs:
        return
    v = attrs[FORMAT_ATTR]
    v = v.item() if isinstance(v, np.generic) else v
    if isinstance(v, bool) or not isinstance(v, numbers.Integral):
        raise Bad(f"{FORMAT_ATTR} = {v!r}: must be an integer file format version")
    if v != FILE_FORMAT:
        newer = " (written by a newer dem-lab: upgrade to read it)" if v > FILE_FORMAT else ""
        raise Bad(f"{FORMAT_ATTR} = {v}: this dem-lab reads file format {FILE_FORMAT}{newer}")


# -- the three levels -----------------------------------------------------------------------------------
def _results(ds) -> None:
    from .cell.records import ADDED_VARS, ANGLE_VARS, RECORD_VARS, STRING_VARS  # the cell package imports this module
    _version(ds.attrs)
    _boundary(ds.attrs)
    for name in RECORD_VARS:
        if name in ADDED_VARS and name not in ds.variables:
            continue
        a = _var(ds, name, ("record",), "s" if name in STRING_VARS else "n")
        if name in FINITE_RECORD_VARS:
            finite(name, a)
    for name in ANGLE_VARS:
        _var(ds, name, ("record", "angle"), "n")
    within("the angle bins (dimension angle)", ds.sizes.get("angle", 0), bounds.ANGLE_BINS.lo, bounds.ANGLE_BINS.hi)
    stage_index = ds.variables["stage_index"].values
    if stage_index.size and (stage_index.min() < 0 or np.any(np.diff(stage_index) < 0)):
        raise Bad(f"stage_index = {stage_index.tolist()[:20]}: must count up from 0")
    within("end_of_stage", ds.variables["end_of_stage"].values, 0, 1)
    within("step", ds.variables["step"].values, 0, 2.0**63)
    within("P_s", ds.variables["P_s"].values, bounds.P_S_N.lo, bounds.P_S_N.hi, " N")


def _snapshots(ds) -> None:
    from .cell.records import SNAP_VELOCITIES  # the cell package imports this module
    if "radius" in ds.variables:
        r = _var(ds, "radius", ("particle",))
        finite("radius", r)
        if r.size == 0:
            raise Bad("radius: no discs (dimension particle has size 0)")
        if r.min() <= 0.0:
            raise Bad(f"radius = {r.min().item()!r} m (disc {int(r.argmin())}): every radius must be > 0 m")
    if ds.sizes.get("snapshot", 0) == 0:
        return
    n = ds.sizes.get("particle", 0)
    if "radius" not in ds.variables:
        raise Bad("no variable radius")
    records = _var(ds, "snapshot_record", ("snapshot",), "i")
    within("snapshot_record", records, 0, ds.sizes.get("record", 0) - 1)
    _var(ds, "snapshot_label", ("snapshot",), "s")
    for name in ("snap_x", "snap_y"):
        finite(name, _var(ds, name, ("snapshot", "particle")))
    velocities = [f"snap_{v}" for v in SNAP_VELOCITIES]
    if any(v in ds.variables for v in velocities):   # older files have none of them
        for name in velocities:
            _var(ds, name, ("snapshot", "particle"))
    walls = _var(ds, "snap_wall_pos", ("snapshot", "wall"))
    if ds.sizes["wall"] != 4:
        raise Bad(f"dimension wall has size {ds.sizes['wall']}, need 4")
    for k, w in enumerate(walls):
        checked_walls(f"snap_wall_pos[{k}]", w)
    ci = _var(ds, "snap_contact_i", ("snapshot", "contact"), "i")
    cj = _var(ds, "snap_contact_j", ("snapshot", "contact"), "i")
    fn = _var(ds, "snap_contact_fn", ("snapshot", "contact"))
    for name, c in (("snap_contact_i", ci), ("snap_contact_j", cj)):
        within(name, c, -1, n - 1)
    if np.any((ci < 0) != (cj < 0)):
        raise Bad("snap_contact_i and snap_contact_j disagree on which entries are padding (-1)")
    finite("snap_contact_fn of a contact", fn[ci >= 0])


def checked_walls(name: str, w) -> None:
    """``core.walls.check_walls`` of a box ``w`` (the walls, or the rectangle of a snapshot's picture),
    refused as :class:`Bad` naming ``name``."""
    try:
        check_walls(w)
    except ValueError as exc:
        raise Bad(f"{name}: {exc}") from None


def _saved(ds) -> dict:
    attrs = ds.attrs
    if "state_json" not in attrs:
        raise Bad("not a saved cell (no state_json attribute); results-only files cannot be restored")
    st = json_attr(attrs, "state_json")
    if not isinstance(st, dict):
        raise Bad(f"attribute state_json = {str(attrs['state_json'])[:80]!r}: must be a JSON object")
    kind = _boundary(attrs)
    missing = [f"state_{v}" for v in kind.state_dims if f"state_{v}" not in ds.variables]
    if missing:
        raise Bad(f"not a complete saved cell: no variable {', '.join(missing)}")
    _scalars(st)
    _attributes(ds)
    kind.check_initial_attrs(attrs)
    _state(ds, st, kind)
    return st


def _boundary(attrs):
    """The file's boundary (``dem_lab.boundary.of_file``), or :class:`Bad`."""
    from .boundary import of_file  # the boundary modules import this module's checks
    try:
        return of_file(attrs)
    except ValueError as exc:
        raise Bad(str(exc)) from None


def _scalars(st: dict) -> None:
    """The simulation's and the cell's scalars of ``state_json``."""
    for key in ("step_count", "time", "rebuilds", "dt", "p_s", "needs_build", "skin", "suction", "target",
                "stage_index"):
        if key not in st:
            raise Bad(f"state_json has no {key!r}")
    _number("state_json step_count", st["step_count"], 0, 2**63 - 1, integer=True)
    _number("state_json rebuilds", st["rebuilds"], 0, 2**63 - 1, integer=True)
    _number("state_json stage_index", st["stage_index"], -1, 2**31, integer=True)
    # every step is at most the largest dt of the bounds long
    _number("state_json time (s)", st["time"], 0.0, st["step_count"] * bounds.DT_S.hi)
    _number("state_json dt (s)", st["dt"], 0.0, bounds.DT_S.hi)
    _number("state_json p_s (N)", st["p_s"], bounds.P_S_N.lo, bounds.P_S_N.hi)
    _number("state_json skin (m)", st["skin"], 0.0, math.inf)
    if st["dt"] <= 0.0 or st["skin"] <= 0.0:
        raise Bad(f"state_json dt = {st['dt']!r} s, skin = {st['skin']!r} m: both must be > 0")
    if not isinstance(st["needs_build"], bool):
        raise Bad(f"state_json needs_build = {st['needs_build']!r}: must be true or false")
    _number("state_json suction (kPa)", st["suction"], bounds.SUCTION_KPA.lo, bounds.SUCTION_KPA.hi, nan=True)
    target = st["target"]
    if not isinstance(target, dict) or set(target) != {"sigma1", "sigma3"}:
        raise Bad(f"state_json target = {target!r}: must be an object of sigma1 and sigma3 (kPa)")
    for k in ("sigma1", "sigma3"):
        _number(f"state_json target {k} (kPa)", target[k], 0.0, bounds.STRESS_KPA.hi)


def _attributes(ds) -> None:
    """The attributes ``restore`` builds the material, fidelity, suction model and specimen from
    (their own constructors check the ranges: ``dem_lab.bounds``), less the boundary's
    (``Boundary.check_initial_attrs``)."""
    from .cell.fidelity import Fidelity  # the cell package imports this module
    attrs = ds.attrs
    needed = {f"material_{f.name}": False for f in fields(Material) if f.name not in Material.ADDED_FIELDS}
    needed.update({f"cell_{f.name}": f.type == "int" for f in fields(Fidelity)})
    needed.update(suction_a=False, suction_b=False, suction_track_void_ratio=True)
    for name, integer in needed.items():
        if name not in attrs:
            raise Bad(f"no attribute {name}")
        _number(f"attribute {name}", attrs[name], integer=integer, nan=name == "cell_dt")
    if "material_capillary_range" in attrs:   # older files have none: 0, the seed's rupture rule
        _number("attribute material_capillary_range (m)", attrs["material_capillary_range"],
                bounds.CAPILLARY_RANGE_M.lo, bounds.CAPILLARY_RANGE_M.hi)
    if attrs["suction_track_void_ratio"] not in (0, 1):
        raise Bad(f"attribute suction_track_void_ratio = {attrs['suction_track_void_ratio']!r}: must be 0 or 1")
    if "stage_duration" in attrs:   # NaN: stages end at equilibrium
        d = _number("attribute stage_duration (s)", attrs["stage_duration"], nan=True)
        if not (math.isnan(d) or bounds.DURATION_S.accepts(d)):
            raise Bad(f"attribute stage_duration = {d!r} s: must be NaN or in {bounds.DURATION_S.interval()}")
    if not isinstance(json_attr(attrs, "specimen_json"), dict):
        raise Bad("attribute specimen_json: must be a JSON object")
    if ds.sizes["angle"] != int(attrs["cell_n_angle_bins"]):
        raise Bad(f"dimension angle has size {ds.sizes['angle']}, the cell's cell_n_angle_bins = "
                   f"{attrs['cell_n_angle_bins']}")


def _state(ds, st: dict, kind) -> None:
    """The ``state_*`` arrays: float64 (int64 indices) as written, dims that agree, and values the step
    kernel can run on without reading outside an array."""
    s = {}
    for name, dims in kind.state_dims.items():
        v = ds.variables[f"state_{name}"]
        want = np.int64 if name in _INT_STATE else np.float64
        if v.dims != dims or v.dtype != want:
            raise Bad(f"state_{name} has dims {v.dims} and dtype {v.dtype}, need {dims} and {np.dtype(want)}")
        s[name] = v.values
    for dim, size in _DIM_SIZES.items():
        if dim in ds.sizes and ds.sizes[dim] != size:
            raise Bad(f"dimension {dim} has size {ds.sizes[dim]}, need {size}")
    r = ds.variables["radius"].values
    n, r_min = r.size, float(r.min())
    for name, a in s.items():
        if name not in _INT_STATE:
            finite(f"state_{name}", a)
    # nothing moves more than the smallest radius in one step: a DEM state resolves every collision
    dt = float(st["dt"])
    step = r_min / dt
    within("|state_vel| (m/s)", np.hypot(*s["vel"].T), 0.0, step, " m/s")
    within("|state_omega| r (m/s)", np.abs(s["omega"]) * r, 0.0, step, " m/s")
    within("state_skin (state_json skin, m)", st["skin"], 0.0, 2.0 * float(r.max()), " m")
    kind.check_state(s, r, float(np.sum(np.pi * r**2)), step)
    _pairs(s["pair_i"], s["pair_j"], n)
    if not st["needs_build"]:
        _pairs_complete(s, r, float(ds.attrs.get("material_capillary_range", 0.0)), kind)


def _pairs_complete(s: dict, r, capillary_range: float, kind) -> None:
    """Every pair touching now (or bridged, within ``capillary_range``) is in the stored Verlet list, as
    the kernels leave it after every call (``core.neighbours``): a list without them would let discs
    pass through each other until the next rebuild. One neighbour search, on checked arrays."""
    n = r.size
    cap = 8 * n + 16
    while True:
        out_i, out_j = np.empty(cap, np.int64), np.empty(cap, np.int64)
        count = kind.saved_pairs(s, r, capillary_range, out_i, out_j)
        if count <= cap:
            break
        cap = count
    touching = out_i[:max(count, 0)] * n + out_j[:max(count, 0)]
    missing = np.flatnonzero(~np.isin(touching, s["pair_i"] * n + s["pair_j"]))
    if missing.size:
        k = int(missing[0])
        raise Bad(f"discs {out_i[k]} and {out_j[k]} touch but are not in the pair table (state_pair_i, "
                   "state_pair_j): the table does not belong to these positions")


def _pairs(i, j, n: int) -> None:
    """The Verlet list as the kernels keep it (``core.neighbours``): pairs ``0 <= i < j < n`` sorted by
    ``(i, j)``, each once."""
    within("state_pair_i", i, 0, n - 1)
    within("state_pair_j", j, 0, n - 1)
    bad = np.flatnonzero(i >= j)
    if bad.size:
        raise Bad(f"state pair {bad[0]} = ({i[bad[0]]}, {j[bad[0]]}): need i < j")
    key = i * n + j
    bad = np.flatnonzero(np.diff(key) <= 0)
    if bad.size:
        k = int(bad[0]) + 1
        raise Bad(f"state pair {k} = ({i[k]}, {j[k]}) after ({i[k - 1]}, {j[k - 1]}): pairs must be sorted "
                   "by (i, j), each once")
