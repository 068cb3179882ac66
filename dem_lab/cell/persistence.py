"""Saving and restoring a cell: its results plus the whole simulation state in one netCDF file.

A saved cell is its results Dataset (docs/results.md) with the simulation's state
(``Simulation.state_dict``, the core's own account of what a restart needs) added as ``state_*``
variables and the cell's own state (suction, stress target, stage count) in the ``state_json``
attribute. :func:`restore_cell` rebuilds the simulation with ``Simulation.from_state``, so a
restored cell continues bit-identically. Files are written atomically (:func:`write_atomic`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import xarray as xr

from .. import boundary as boundaries
from ..atomic import replacing
from ..core import Material
from ..specimen import Specimen
from ..validation import FILE_FORMAT, FORMAT_ATTR, RestoreError, check_saved, read_dataset
from .fidelity import Fidelity
from .records import RecordBuffer, encoding
from .suction import SuctionModel

# state_json keys of the simulation (local_damping and mass_scale come from the fidelity) and of the cell
_SIM_KEYS = ("step_count", "time", "rebuilds", "dt", "p_s", "needs_build", "skin")
_CELL_KEYS = ("suction", "target", "stage_index")


def write_atomic(ds: xr.Dataset, path) -> None:
    """Write ``ds`` as compressed netCDF4 (``records.encoding``) through a temporary file in the same
    directory and ``os.replace`` (``dem_lab.atomic``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with replacing(path) as tmp:
        ds.to_netcdf(tmp, engine="netcdf4", encoding=encoding(ds))


def saved_dataset(cell) -> xr.Dataset:
    """``cell.results`` plus the full state (``state_*`` variables and the ``state_json`` attr): a file
    of it restores (:func:`restore_cell`) to a cell that continues bit-identically."""
    ds = cell.results
    state = cell.sim.state_dict()
    for name, dims in cell.specimen.bounded_by.state_dims.items():
        ds["state_" + name] = (dims, state[name], {"long_name": "saved simulation state (restart)", "units": "SI"})
    saved = {k: (bool(state[k]) if k == "needs_build" else state[k]) for k in _SIM_KEYS}
    saved.update({k: getattr(cell, k) for k in _CELL_KEYS})
    ds.attrs["state_json"] = json.dumps(saved)
    ds.attrs[FORMAT_ATTR] = FILE_FORMAT
    return ds


def save_cell(cell, path) -> None:
    """Write :func:`saved_dataset` to ``path`` (atomic)."""
    write_atomic(saved_dataset(cell), path)


def restore_cell(cls, path, autosave=None, progress: bool | None = None, threads: int | None = None,
                 on_record=None, every_n_steps=None):
    """The cell of class ``cls`` saved in ``path`` by :func:`save_cell`, continuing exactly as the
    original would (on any ``threads``: a performance setting, not saved). The hooks ``on_record``
    and ``every_n_steps`` are not saved either (functions cannot be) and are given again here."""
    ds = read_dataset(path, "a saved cell")
    st = check_saved(ds, path)
    try:
        spec, material, fidelity, model, sim = _rebuild(ds, st)
    except (ValueError, TypeError) as exc:   # what the constructors refuse beyond check_saved (dt, cell width)
        raise RestoreError(path, str(exc)) from exc
    duration = float(ds.attrs.get("stage_duration", math.nan))
    cell = cls(spec, material, fidelity, model, bool(ds.attrs["suction_track_void_ratio"]), autosave=autosave,
               progress=progress, threads=threads, stage_duration=None if math.isnan(duration) else duration, sim=sim,
               on_record=on_record, every_n_steps=every_n_steps)
    cell.suction, cell.target, cell.stage_index = (st[k] for k in _CELL_KEYS)
    cell.records = RecordBuffer.from_dataset(ds)
    return cell


def _rebuild(ds: xr.Dataset, st: dict) -> tuple:
    """``(specimen, material, fidelity, suction model, simulation)`` of a Dataset that passed
    ``validation.check_saved``."""
    attrs = ds.attrs
    kind = boundaries.of_file(attrs)
    material = Material.from_attrs(attrs)
    fidelity = Fidelity.from_attrs(attrs)
    state = {name: ds["state_" + name].values for name in kind.state_dims}
    state["radius"] = ds["radius"].values
    state.update({k: st[k] for k in _SIM_KEYS})
    state.update(local_damping=fidelity.local_damping, mass_scale=fidelity.mass_scale)
    sim = kind.simulation_class().from_state(state, material)
    spec = kind.specimen(Specimen, state["pos"], state["radius"], kind.initial_shape(attrs),
                         json.loads(attrs["specimen_json"]))
    return spec, material, fidelity, SuctionModel(float(attrs["suction_a"]), float(attrs["suction_b"])), sim
