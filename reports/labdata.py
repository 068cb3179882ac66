"""Laboratory data from CSV (schema in ``docs/lab_csv.md``), compared with the DEM on seed section 4.1.

The seed ships no digitized Kaolin-clay data (its Figs 3-5 are pictures), so the report compares
qualitatively by default; a user adds measured tests with ``--lab FILE``. Lab tests are triaxial
(axisymmetric): ``sigma3 = p - q/3``, ``sigma1 = p + 2q/3``, so ``stress_ratio = sigma1/sigma3``.
The bond of a lab test is the matric suction ``s`` [kPa]; wetting is a ``wet`` stage (seed Fig 3, 5).
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np

from dem_lab import bounds, stages

from .records import Test

STAGES = tuple(k.name for k in stages.STAGES.values() if k.lab)   # the stage kinds lab CSV may name
TEXT = ("test_id", "stage")
# column -> {unit as written: factor to the report's unit (kPa or 1)}
STRESS = {"kPa": 1.0, "Pa": 1e-3, "MPa": 1e3}
STRAIN = {"1": 1.0, "-": 1.0, "%": 1e-2}
UNITS = {"p": STRESS, "q": STRESS, "s": STRESS, "e": {"1": 1.0, "-": 1.0},
         "eps1": STRAIN, "eps3": STRAIN, "epsv": STRAIN}
# column -> physical plausibility bound on the value in the report's unit (kPa or 1); refused outside it
PLAUSIBLE = {"p": bounds.LAB_STRESS_KPA, "q": bounds.LAB_DEVIATOR_KPA, "s": bounds.SUCTION_KPA,
             "e": bounds.LAB_VOID_RATIO, "eps1": bounds.LAB_STRAIN, "eps3": bounds.LAB_STRAIN,
             "epsv": bounds.LAB_STRAIN}
HEADER = re.compile(r"^\s*([A-Za-z0-9_]+)\s*(?:\[\s*([^\]]*?)\s*\])?\s*$")
MISSING = ("", "nan", "NaN", "NA")


class LabDataError(ValueError):
    """A lab CSV that does not follow ``docs/lab_csv.md``; the message names file, row and column."""


def _fail(path: Path, row: int, column: str, why: str):
    raise LabDataError(f"{path}: row {row}, column '{column}': {why}")


def read_lab_csv(path: str | Path) -> list[Test]:
    """Parse one lab CSV into tests (rows grouped by ``test_id`` in file order).

    Row numbers in error messages are line numbers of the file (comments included).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise LabDataError(f"{path}: not UTF-8 text ({exc.reason} at byte offset {exc.start}); "
                           "save the CSV as UTF-8") from None
    except OSError as exc:
        raise LabDataError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        return _parse(path, text)
    except csv.Error as exc:   # e.g. a NUL byte
        raise LabDataError(f"{path}: not a CSV file ({exc})") from None


def _parse(path: Path, text: str) -> list[Test]:
    lines = text.splitlines()
    synthetic = any(ln.lstrip().startswith("#") and "SYNTHETIC" in ln.upper() for ln in lines)
    numbered = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith("#")]
    if not numbered:
        _fail(path, 1, "test_id", "no header line")
    hrow, header = numbered[0]
    names = next(csv.reader([header]))
    cols: dict[str, tuple[int, float, str]] = {}
    for k, raw in enumerate(names):
        m = HEADER.match(raw)
        if not m:
            _fail(path, hrow, raw, "header must read 'name [unit]'")
        name, unit = m.group(1), m.group(2)
        if name in cols:
            _fail(path, hrow, raw, f"duplicate column: '{cols[name][2]}' is the same quantity")
        if name in TEXT:
            if unit not in (None, ""):
                _fail(path, hrow, raw, f"'{name}' is text and takes no unit")
            cols[name] = (k, 1.0, raw)
        elif name in UNITS:
            if unit not in UNITS[name]:
                _fail(path, hrow, raw, f"unknown unit {unit!r}; use one of {sorted(UNITS[name])}")
            cols[name] = (k, UNITS[name][unit], raw)
    for name in (*TEXT, *UNITS):
        if name not in cols:
            _fail(path, hrow, name, "missing column")
    rows: dict[str, list[dict]] = {}
    for lineno, ln in numbered[1:]:
        vals = next(csv.reader([ln]))
        if len(vals) < len(names):
            _fail(path, lineno, names[len(vals)], f"row has {len(vals)} fields, header has {len(names)}")
        if len(vals) > len(names):
            _fail(path, lineno, f"field {len(names) + 1}", f"row has {len(vals)} fields, header has {len(names)}")
        r = {}
        for name, (k, factor, raw) in cols.items():
            v = vals[k].strip()
            if name in TEXT:
                if not v:
                    _fail(path, lineno, raw, "empty")
                if name == "stage" and v not in STAGES:
                    _fail(path, lineno, raw, f"unknown stage {v!r}; use one of {list(STAGES)}")
                r[name] = v
            elif v in MISSING:
                r[name] = np.nan
            else:
                try:
                    r[name] = float(v) * factor
                except ValueError:
                    _fail(path, lineno, raw, f"{v!r} is not a number")
                if not np.isfinite(r[name]):
                    _fail(path, lineno, raw, f"{v!r} is not a finite number")
                bound = PLAUSIBLE[name]
                if not bound.accepts(r[name]):
                    unit = bound.unit or "as a fraction"
                    _fail(path, lineno, raw, f"{v} is {r[name]:g} {unit}: not physically plausible; "
                                             f"{bound.range_text()}")
        rows.setdefault(r["test_id"], []).append(r)
    if not rows:
        _fail(path, hrow + 1, "test_id", "no data rows")
    return [_test(path, tid, rs, synthetic) for tid, rs in rows.items()]


def _test(path: Path, tid: str, rows: list[dict], synthetic: bool) -> Test:
    col = {k: np.array([r[k] for r in rows], dtype=float) for k in UNITS}
    stage = np.array([r["stage"] for r in rows])
    change = np.r_[True, stage[1:] != stage[:-1]]
    stage_index = np.cumsum(change) - 1
    end = np.r_[stage[1:] != stage[:-1], True].astype(int)
    s3, s1 = col["p"] - col["q"] / 3, col["p"] + 2 * col["q"] / 3
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(s3 > 0, s1 / s3, np.nan)
    rec = {"stage": stage, "stage_index": stage_index, "end_of_stage": end, "p": col["p"], "q": col["q"],
           "stress_ratio": ratio, "eps1": col["eps1"], "eps3": col["eps3"], "epsv": col["epsv"], "e": col["e"]}
    return Test(test_id=tid, origin=path.name, rec=rec, bond=col["s"], bond_name="s", bond_unit="kPa",
                figures=None, synthetic=synthetic)
