"""Read a programme's output directory (``docs/results.md``): ``manifest.json`` and ``<test_id>.nc``.

Reports read result files only; nothing here runs a simulation.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dem_lab.validation import RestoreError, check_snapshots, read_dataset

from .records import Test


@dataclass
class Programme:
    """The result files of one directory and what the manifest says about each test."""

    directory: Path
    tests: list[Test]
    manifest: dict = field(default_factory=dict)
    status: dict[str, str] = field(default_factory=dict)   # test_id -> status from the manifest
    problems: list[str] = field(default_factory=list)      # unreadable files, missing attrs
    unreadable: list[str] = field(default_factory=list)    # the problems of files that could not be read


def _attr_float(attrs: dict, name: str) -> float | None:
    v = attrs.get(name)
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) else None


def _figures(attrs: dict) -> frozenset[str]:
    raw = str(attrs.get("figures", ""))
    return frozenset(f.strip().lower().removeprefix("fig") for f in raw.split(",") if f.strip())


def read_result(path: Path) -> Test:
    """One result file -> :class:`Test` (per-record variables of ``docs/results.md``). A file with the
    word SYNTHETIC in any attribute is marked synthetic (test data, not a simulation). A file that
    fails ``validation.check_snapshots`` is a ``RestoreError`` naming it and its first inconsistency."""
    ds = read_dataset(path)
    check_snapshots(ds, path)
    rec = {k: ds[k].values.astype(float) for k in ("p", "q", "stress_ratio", "eps1", "eps3", "epsv", "e")}
    rec["stage"] = ds["stage"].values.astype(str)
    for k in ("stage_index", "end_of_stage"):
        rec[k] = ds[k].values.astype(int)
    a = dict(ds.attrs)
    init = _attr_float(a, "initial_P_s")
    synthetic = any("SYNTHETIC" in str(v) for v in a.values())
    return Test(test_id=str(a.get("test_id", path.stem)), origin="DEM", rec=rec,
                bond=ds["P_s"].values.astype(float), figures=_figures(a), path=str(a.get("path", "")),
                initial_bond=init if init is not None else float("nan"), wet_p=_attr_float(a, "wet_p"),
                wet_stress_ratio=_attr_float(a, "wet_stress_ratio"), ds=ds, synthetic=synthetic, attrs=a)


def _manifest_status(manifest: dict) -> dict[str, str]:
    """test_id -> status, from ``tests`` given either as a list of objects or a mapping."""
    tests = manifest.get("tests", {})
    if isinstance(tests, dict):
        items = tests.items()
    else:
        items = ((t.get("test_id", t.get("id", "?")), t) for t in tests if isinstance(t, dict))
    return {str(k): str(v.get("status", "?") if isinstance(v, dict) else v) for k, v in items}


def load_programme(directory: str | Path) -> Programme:
    """Every ``*.nc`` of ``directory`` (sorted by name) and its ``manifest.json`` when present."""
    d = Path(directory)
    prog = Programme(d, [])
    mf = d / "manifest.json"
    if mf.exists():
        try:
            prog.manifest = json.loads(mf.read_text())
            prog.status = _manifest_status(prog.manifest)
        except (json.JSONDecodeError, AttributeError, UnicodeDecodeError) as exc:
            prog.problems.append(f"{mf.name}: unreadable manifest ({exc})")
            prog.unreadable.append(prog.problems[-1])
    for f in sorted(d.glob("*.nc")):
        try:
            t = read_result(f)
        except RestoreError as exc:
            prog.problems.append(f"{f.name}: not a readable result file ({exc.reason})")
            prog.unreadable.append(prog.problems[-1])
            continue
        except (OSError, KeyError, ValueError) as exc:
            prog.problems.append(f"{f.name}: not a readable result file ({type(exc).__name__}: {exc})")
            prog.unreadable.append(prog.problems[-1])
            continue
        if not t.figures:
            prog.problems.append(f"{f.name}: no 'figures' attr, so it feeds no figure")
        prog.tests.append(t)
    return prog
