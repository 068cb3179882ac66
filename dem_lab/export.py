"""Export the snapshots of result files as VTK files for ParaView (docs/results.md, "ParaView").

``dem-lab export DIR --vtk`` (a run directory or one result file) or :func:`export_vtk` writes, per
result file ``<test_id>.nc``, one ``<test_id>/<test_id>_NNNN.vtu`` per snapshot (an unstructured
grid, written by meshio) and ``<test_id>.pvd``, the time series ParaView opens as one animation.
Each ``.vtu`` holds, in metres with z = 0:

* **points**: the ``n`` disc centres, then the 4 corners of the walls' box; point data ``radius``
  (m), ``velocity`` (m/s, z = 0) and ``omega`` (rad/s) when the file stores them (``snap_vx``,
  ``snap_vy``, ``snap_omega``; older files do not, and then those arrays are left out),
  ``contacts`` (contacts carrying force) and ``f_n_sum`` (N, the sum of the normal forces on the
  disc); 0 at the corners. The net force on a disc is not stored in result files.
* **cells**: a ``vertex`` per disc, a ``line`` per contact between the two centres (in a periodic
  cell only those inside it: the centres are wrapped, ``Boundary.drawn_pairs``; no such block in a
  snapshot without contacts) and the 4 wall (or cell) lines; cell data ``f_n`` (N, the contact
  normal force ``N + P_s``, seed Eq. 7; 0 on the other cells) and ``cell_kind`` (0 disc,
  1 contact, 2 wall), so that ParaView's Threshold filter separates them.

The ``.pvd`` lists the snapshots in time order with ``timestep`` = the record's ``time``; a
snapshot of the same record as the one before it (``start:wet`` after the closing snapshot of the
previous stage: the same state) is written as a ``.vtu`` but left out of the time series, whose
time steps must differ. Needs meshio (``pip install 'dem-lab[vtk]'``).
"""

from __future__ import annotations

import argparse
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import xarray as xr

from .boundary import of_file
from .validation import RestoreError, check_snapshots, read_dataset

VTK_EXTRA = "pip install 'dem-lab[vtk]'  (meshio)"


def _meshio():
    try:
        import meshio
    except ModuleNotFoundError as exc:
        raise ModuleNotFoundError(f"VTK export needs meshio: {VTK_EXTRA}") from exc
    return meshio


def snapshot_mesh(ds: xr.Dataset, k: int):
    """Snapshot ``k`` of a result Dataset as a ``meshio.Mesh`` (module docstring)."""
    meshio = _meshio()
    x, y = ds["snap_x"].values[k].astype(float), ds["snap_y"].values[k].astype(float)
    n = x.size
    left, right, bottom, top = ds["snap_wall_pos"].values[k].astype(float)
    corners = np.array([[left, bottom], [right, bottom], [right, top], [left, top]])
    ci, cj = ds["snap_contact_i"].values[k].astype(np.int64), ds["snap_contact_j"].values[k].astype(np.int64)
    fn = ds["snap_contact_fn"].values[k].astype(float)
    ok = (ci >= 0) & (cj >= 0) & np.isfinite(fn)
    ci, cj, fn = ci[ok], cj[ok], fn[ok]
    pad = np.zeros(4)
    point_data = {"radius": np.r_[ds["radius"].values.astype(float), pad],
                  "contacts": np.bincount(np.r_[ci, cj], minlength=n + 4).astype(np.int32),
                  "f_n_sum": np.bincount(np.r_[ci, cj], weights=np.r_[fn, fn], minlength=n + 4)}
    if all(f"snap_{v}" in ds for v in ("vx", "vy", "omega")):
        point_data["velocity"] = np.c_[np.r_[ds["snap_vx"].values[k], pad], np.r_[ds["snap_vy"].values[k], pad],
                                       np.zeros(n + 4)]
        point_data["omega"] = np.r_[ds["snap_omega"].values[k].astype(float), pad]
    walls = n + np.array([[0, 1], [1, 2], [2, 3], [3, 0]])
    drawn = of_file(ds.attrs).drawn_pairs(x, y, ci, cj, (left, right, bottom, top))
    ci, cj, fn = ci[drawn], cj[drawn], fn[drawn]
    blocks = [("vertex", np.arange(n, dtype=np.int64)[:, None], np.zeros(n), 0),
              ("line", np.c_[ci, cj], fn, 1), ("line", walls, pad, 2)]
    blocks = [b for b in blocks if b[1].shape[0]]   # a snapshot without contacts has no contact block
    return meshio.Mesh(
        np.c_[np.r_[x, corners[:, 0]], np.r_[y, corners[:, 1]], np.zeros(n + 4)],
        [(kind, cells) for kind, cells, _, _ in blocks],
        point_data=point_data,
        cell_data={"f_n": [values for _, _, values, _ in blocks],
                   "cell_kind": [np.full(cells.shape[0], code, np.int32) for _, cells, _, code in blocks]},
    )


def export_dataset(ds: xr.Dataset, out_dir, name: str) -> Path:
    """Write ``out_dir/name/name_NNNN.vtu`` per snapshot and ``out_dir/name.pvd``; returns the .pvd."""
    meshio = _meshio()
    out_dir = Path(out_dir)
    (out_dir / name).mkdir(parents=True, exist_ok=True)
    records = np.asarray(ds["snapshot_record"].values, int)
    times = np.asarray(ds["time"].values, float)[records] if records.size else np.array([])
    collection = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    series = ET.SubElement(collection, "Collection")
    for k in range(records.size):
        rel = f"{name}/{name}_{k:04d}.vtu"
        meshio.write(out_dir / rel, snapshot_mesh(ds, k), file_format="vtu")
        if k == 0 or records[k] != records[k - 1]:
            ET.SubElement(series, "DataSet", timestep=repr(float(times[k])), group="", part="0", file=rel)
    pvd = out_dir / f"{name}.pvd"
    ET.ElementTree(collection).write(pvd, xml_declaration=True, encoding="utf-8")
    return pvd


def export_vtk(source, out_dir=None) -> list[Path]:
    """VTK files of every snapshot of ``source``: a result file, or a run directory (every ``*.nc``).

    ``out_dir`` defaults to ``DIR/vtk`` (beside a single file: ``<file>_vtk``). Returns the ``.pvd``
    files written, one per result file with snapshots. Every file is checked first
    (``validation.check_snapshots``): one that is not a readable result file is a ``RestoreError``
    naming it, and then nothing is written.
    """
    src = Path(source)
    files = sorted(src.glob("*.nc")) if src.is_dir() else [src]
    if not files or not all(f.is_file() for f in files):
        raise FileNotFoundError(f"{src}: no result files (*.nc)")
    out = Path(out_dir) if out_dir is not None else (src / "vtk" if src.is_dir() else src.with_name(src.stem + "_vtk"))
    datasets = [(f, read_dataset(f)) for f in files]
    for f, ds in datasets:   # every file checked before anything is written
        check_snapshots(ds, f)
    return [export_dataset(ds, out, str(ds.attrs.get("test_id", f.stem))) for f, ds in datasets
            if "snap_x" in ds and ds.sizes.get("snapshot", 0) > 0]


# -- command line -----------------------------------------------------------------------------------

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", metavar="DIR", help="programme output directory, or one result file (.nc)")
    parser.add_argument("--vtk", action="store_true",
                        help="write the snapshots as VTK for ParaView: a .vtu per snapshot and a .pvd per test")
    parser.add_argument("--out", metavar="DIR", default=None, help="output directory (default DIR/vtk)")


def main(args: argparse.Namespace) -> int:
    """Export snapshots of result files to other formats (VTK for ParaView)."""
    if not args.vtk:
        print("dem-lab export: choose a format: --vtk", file=sys.stderr)
        return 2
    try:
        written = export_vtk(args.source, args.out)
    except (FileNotFoundError, ModuleNotFoundError, OSError, KeyError, RestoreError) as exc:
        print(f"dem-lab export: {exc}", file=sys.stderr)
        return 2
    for p in written:
        print(p)
    if not written:
        print(f"dem-lab export: {args.source}: no snapshots to export", file=sys.stderr)
    return 0
