"""Parameter grids: a test with a ``[test.sweep]`` table expands into one test per grid point.

::

    [[test]]
    id = "wet_Ps{P_s_N}_p{p}"            # ids derived from the values: wet_Ps20_p98, ...
    figures = "6b,7"
    stages = [{stage = "set_adhesion", P_s_N = "{P_s_N}"}, {stage = "compress", p_kPa = "{p}"}, ...]
    [test.sweep]
    P_s_N = [5, 20]                    # N
    p = [10, 98, 400]                  # kPa

A string that is exactly ``"{name}"`` is replaced by the value (keeping its type); ``{name}``
inside a longer string is replaced by the value's text (``%g`` for numbers). Without a
placeholder in ``id`` the values are appended (``ID_P_s_N5_p98``). The grid is the Cartesian
product in the order the sweep keys are written; the points run as independent tests.

:func:`open_run` opens the result files of a programme directory as one dataset with ``test`` and
``replicate`` dimensions, the sweep values as coordinates ``sweep_<name>``.
"""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

import numpy as np
import xarray as xr

from .schema import Problems

_PLACEHOLDER = re.compile(r"\{([A-Za-z_]\w*)\}")
_NAME = re.compile(r"^[A-Za-z_]\w*$")


def fmt(value) -> str:
    """Text of a sweep value in ids and strings: ``%g`` for numbers."""
    if isinstance(value, float | int) and not isinstance(value, bool):
        return f"{value:g}"
    return str(value)


def check_sweep(sweep, where: str, problems: Problems) -> dict[str, list]:
    """``{name: [values]}`` with identifier names and non-empty lists of scalars."""
    if not isinstance(sweep, dict) or not sweep:
        problems.add(where, sweep, "must be a table of name = [values], at least one")
        return {}
    out = {}
    for name, values in sweep.items():
        at = f"{where}.{name}"
        if not _NAME.match(name):
            problems.add(at, values, "a sweep name must be an identifier (letters, digits, _)")
        elif not isinstance(values, list) or not values:
            problems.add(at, values, "must be a non-empty list of values")
        elif any(isinstance(v, dict | list) for v in values):
            problems.add(at, values, "sweep values must be numbers, strings or booleans")
        elif len({json.dumps(v) for v in values}) != len(values):
            problems.add(at, values, "repeated value")
        else:
            out[name] = values
    return out


def _substitute(obj, point: dict, where: str, problems: Problems, used: set):
    if isinstance(obj, dict):
        return {k: _substitute(v, point, f"{where}.{k}", problems, used) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_substitute(v, point, f"{where}[{i}]", problems, used) for i, v in enumerate(obj)]
    if not isinstance(obj, str) or "{" not in obj:
        return obj
    names = _PLACEHOLDER.findall(obj)
    for name in names:
        if name not in point:
            problems.add(where, obj, f"unknown sweep variable '{name}' (the sweep defines: "
                         f"{', '.join(point) or 'nothing'})")
            return obj
        used.add(name)
    whole = _PLACEHOLDER.fullmatch(obj)
    if whole:
        return point[whole.group(1)]
    return _PLACEHOLDER.sub(lambda m: fmt(point[m.group(1)]), obj)


def expand(test: dict, where: str, problems: Problems) -> list[tuple[str, dict, dict]]:
    """One raw ``[[test]]`` table -> ``[(where, test, point)]``, one per grid point."""
    if "sweep" not in test:
        return [(where, test, {})]
    grid = check_sweep(test["sweep"], f"{where}.sweep", problems)
    if not grid:
        return []
    body = {k: v for k, v in test.items() if k != "sweep"}
    out, used = [], set()
    for values in itertools.product(*grid.values()):
        point = dict(zip(grid, values, strict=True))
        label = ",".join(f"{k}={fmt(v)}" for k, v in point.items())
        n = len(problems)
        t = _substitute(body, point, f"{where}{{{label}}}", problems, used)
        if len(problems) > n:
            return []
        tid = t.get("id")
        if isinstance(tid, str) and not _PLACEHOLDER.search(str(body.get("id", ""))):
            t["id"] = tid + "".join(f"_{k}{fmt(v)}" for k, v in point.items())
        out.append((f"{where}{{{label}}}", t, point))
    for name in grid:
        if name not in used:
            problems.add(f"{where}.sweep.{name}", grid[name], "not used: no \"{" + name + "}\" in the test")
    return out


RUN_DIMS = ("test", "replicate", "stage_index", "sample")
CLOSING = -1     # the ``sample`` of the record that closes a stage (its settled state)
_FILL = {"f": np.nan, "i": -1, "u": 0, "b": False, "O": "", "U": ""}


def open_run(directory, tests=None) -> xr.Dataset:
    """Every result file of a programme run as one dataset (docs/results.md, "A whole run").

    Dimensions ``test`` (the base test id: ``replicate_of``, else ``test_id``), ``replicate``
    (``0 .. k-1``), ``stage_index`` and ``sample``; records are placed by the stage they belong to
    and their place in it, never by their position in the file: ``sample = -1`` is the record that
    closes the stage (its settled state, ``end_of_stage = 1``), ``sample = 0, 1, ...`` the records
    taken while it ran, in order (one every ``cell_record_interval`` DEM steps from the start of a
    compress, load, hold or shear stage; a wetting restarts the interval at each increment).
    ``stage_time`` (s) is the time since the stage began. Integer variables stay integers, padded
    with -1 where a test has no such record (floats with NaN, strings with ""); ``present`` is True
    where a record exists. The per-file attrs ``test_id``, ``seed``, ``figures``, ``path``,
    ``initial_P_s`` (N), ``wet_p`` (kPa), ``wet_stress_ratio`` and the sweep values (``sweep_<name>``)
    are coordinates on (``test``, ``replicate``); attrs equal in every file are kept. Snapshot
    variables stay in the files (``xr.open_dataset``, or ``dem-lab export --vtk``).

    ``tests``: the test ids (file names) to open, default every ``*.nc`` of the directory.
    """
    d = Path(directory)
    files = [d / f"{t}.nc" for t in tests] if tests is not None else sorted(d.glob("*.nc"))
    if not files:
        raise FileNotFoundError(f"{d}: no result files (*.nc)")
    parts = []
    for f in files:
        with xr.open_dataset(f, engine="netcdf4") as ds:
            parts.append(ds.load())
    where = [_place(ds) for ds in parts]
    bases = list(dict.fromkeys(_base(ds) for ds in parts))
    n_rep = max(int(ds.attrs.get("replicate", 0)) for ds in parts) + 1
    stages = np.arange(max(int(w[0].max(initial=-1)) for w in where) + 1)
    samples = np.arange(CLOSING, max(int(w[1].max(initial=-1)) for w in where) + 1)
    slot = [(bases.index(_base(ds)), int(ds.attrs.get("replicate", 0))) for ds in parts]
    shape = (len(bases), n_rep, stages.size, samples.size)

    def spread(name):
        first = next(ds[name] for ds in parts if name in ds)
        extra = first.shape[1:]
        kind = first.dtype.kind
        out = np.full(shape + extra, _FILL.get(kind, np.nan), dtype=object if kind in "OU" else first.dtype)
        for ds, (ti, ri), (si, mi) in zip(parts, slot, where, strict=True):
            if name in ds:
                out[ti, ri, si, mi - CLOSING] = ds[name].values
        return xr.Variable(RUN_DIMS + first.dims[1:], out, first.attrs)

    names = [n for n in parts[0].variables if parts[0][n].dims[:1] == ("record",) and n != "stage_index"]
    names += [n for ds in parts[1:] for n in ds.variables if ds[n].dims[:1] == ("record",)
              and n not in names and n != "stage_index"]
    data = {n: spread(n) for n in names if n not in parts[0].coords}
    present = np.zeros(shape, bool)
    start = np.full(shape, np.nan)
    for ds, (ti, ri), (si, mi) in zip(parts, slot, where, strict=True):
        present[ti, ri, si, mi - CLOSING] = True
        start[ti, ri, si, mi - CLOSING] = _stage_start(ds)
    coords = {"test": bases, "replicate": np.arange(n_rep), "stage_index": stages, "sample": samples}
    coords.update({n: spread(n) for n in names if n in parts[0].coords})
    if "time" in coords:
        coords["stage_time"] = xr.Variable(RUN_DIMS, coords["time"].values - start,
                                           {"units": "s", "long_name": "time since the stage began"})
    data["present"] = xr.Variable(RUN_DIMS, present, {"long_name": "a record exists at this place"})
    coords.update(_test_coordinates(parts, slot, (len(bases), n_rep)))
    if "angle" in parts[0].coords:
        coords["angle"] = parts[0]["angle"]
    common = {k: v for k, v in parts[0].attrs.items() if k not in _PER_TEST
              and all(k in ds.attrs and _same(ds.attrs[k], v) for ds in parts[1:])}
    return xr.Dataset(data, coords=coords, attrs=common)


#: older name of :func:`open_run`
open_sweep = open_run


def _base(ds) -> str:
    a = ds.attrs
    return str(a.get("replicate_of") or a.get("test_id") or "")


def _place(ds) -> tuple[np.ndarray, np.ndarray]:
    """(stage index, sample) of every record (:func:`open_run`)."""
    si = np.asarray(ds["stage_index"].values, int)
    closing = np.asarray(ds["end_of_stage"].values, int) == 1
    sample = np.full(si.size, CLOSING)
    for s in np.unique(si):
        running = (si == s) & ~closing
        sample[running] = np.arange(running.sum())
    return si, sample


def _stage_start(ds) -> np.ndarray:
    """Time at which each record's stage began: the time of the record closing the stage before (0 for the first)."""
    si = np.asarray(ds["stage_index"].values, int)
    t = np.asarray(ds["time"].values, float)
    out = np.zeros(si.size)
    for s in np.unique(si):
        before = np.flatnonzero(si < s)
        out[si == s] = t[before[-1]] if before.size else 0.0
    return out


_COORD_ATTRS = ("test_id", "seed", "figures", "path", "initial_P_s", "wet_p", "wet_stress_ratio")
#: attrs of one test that a whole run does not share even when its files agree (one test, one file)
_PER_TEST = (*_COORD_ATTRS, "replicate", "replicate_of", "title", "history", "description", "test_json",
             "sweep_json", "specimen_seed")


def _test_coordinates(parts, slot, shape) -> dict:
    """The per-file attrs of :data:`_COORD_ATTRS` and the sweep values as coordinates on (test, replicate)."""
    values = [_test_coords_from_attrs(ds.attrs) for ds in parts]
    out = {}
    for name in dict.fromkeys(k for v in values for k in v):
        given = [v[name] for v in values if name in v]
        kind = np.asarray(given).dtype.kind
        arr = np.full(shape, _FILL.get(kind, ""), dtype=object if kind in "OU" else np.asarray(given).dtype)
        for v, (ti, ri) in zip(values, slot, strict=True):
            if name in v:
                arr[ti, ri] = v[name]
        out[name] = (("test", "replicate"), arr)
    return out


def _test_coords_from_attrs(attrs) -> dict:
    c = {k: attrs[k] for k in _COORD_ATTRS if k in attrs}
    c.update({f"sweep_{k}": v for k, v in json.loads(attrs.get("sweep_json", "{}")).items()})
    return {k: v.item() if isinstance(v, np.generic) else v for k, v in c.items()}


def _same(a, b) -> bool:
    try:
        return bool(np.all(a == b)) or (isinstance(a, float) and isinstance(b, float) and np.isnan(a) and np.isnan(b))
    except (TypeError, ValueError):
        return False
