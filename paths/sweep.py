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

:func:`open_sweep` opens the result files of a programme directory as one dataset along a
``test`` dimension (``xr.open_mfdataset``), with the sweep values as coordinates ``sweep_<name>`` on ``test``.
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


def open_sweep(directory, tests=None, **kwargs) -> xr.Dataset:
    """The result files of a programme directory as one dataset along a ``test`` dimension.

    ``tests``: test ids (default every ``*.nc`` of the directory, in name order). Dimensions
    without a coordinate (``record``, ``snapshot``, ``contact``, ...) get an integer index, so
    records of different lengths are padded with NaN (outer join); attrs that differ between
    files are dropped from the combined attrs, and the per-test attrs ``test_id``, ``figures``,
    ``path``, ``initial_P_s`` (N), ``wet_p`` (kPa), ``wet_stress_ratio`` and the sweep values (as
    ``sweep_<name>``) become coordinates on ``test``. Extra keyword arguments go to ``xr.open_mfdataset``.
    """
    d = Path(directory)
    files = [d / f"{t}.nc" for t in tests] if tests is not None else sorted(d.glob("*.nc"))
    if not files:
        raise FileNotFoundError(f"{d}: no result files (*.nc)")
    coords = [_test_coords(f) for f in files]
    names = sorted({k for c in coords for k in c})

    def preprocess(ds):
        c = _test_coords_from_attrs(ds.attrs)
        ds = ds.assign_coords({d: np.arange(n) for d, n in ds.sizes.items() if d not in ds.coords})
        ds = ds.expand_dims(test=[c["test_id"]])
        return ds.assign_coords({k: ("test", [c.get(k, _missing(k, coords))]) for k in names if k != "test_id"})

    opts = {"combine": "nested", "concat_dim": "test", "join": "outer", "data_vars": "all", "coords": "different",
            "compat": "no_conflicts", "combine_attrs": "drop_conflicts", "engine": "netcdf4"}
    opts.update(kwargs)
    try:
        import dask  # noqa: F401
    except ImportError:  # open_mfdataset needs dask; the same combination eagerly
        parts = [preprocess(xr.open_dataset(f, engine="netcdf4").load()) for f in files]
        return xr.combine_nested(parts, concat_dim="test", join="outer", data_vars="all", coords="different",
                                 compat="no_conflicts", combine_attrs="drop_conflicts")
    return xr.open_mfdataset([str(f) for f in files], preprocess=preprocess, **opts)


_COORD_ATTRS = ("test_id", "figures", "path", "initial_P_s", "wet_p", "wet_stress_ratio")


def _test_coords_from_attrs(attrs) -> dict:
    c = {k: attrs[k] for k in _COORD_ATTRS if k in attrs}
    c.update({f"sweep_{k}": v for k, v in json.loads(attrs.get("sweep_json", "{}")).items()})
    return c


def _test_coords(path: Path) -> dict:
    with xr.open_dataset(path, engine="netcdf4") as ds:
        return _test_coords_from_attrs(ds.attrs)


def _missing(name, coords):
    vals = [c[name] for c in coords if name in c]
    return float("nan") if vals and all(isinstance(v, float | int) for v in vals) else ""
