"""Records and snapshots of a cell, assembled into an ``xarray.Dataset`` (docs/results.md).

The Dataset follows CF-1.10 where it applies: ``time`` and ``eps1`` are coordinates of ``record``,
every number has ``units``, strings have none, and the global attributes carry ``Conventions``,
``title``, ``history``, ``source`` (version and git commit) and ``references`` (the seed paper).
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from ..provenance import cf_attrs
from ..stages import end_reason_text

# name -> (units, long_name); the order is the order of variables in the Dataset
RECORD_VARS = {
    "time": ("s", "simulated time"),
    "step": ("1", "DEM step count"),
    "stage": ("", "stage kind"),
    "stage_index": ("1", "index of the stage in run order"),
    "end_of_stage": ("1", "1 on the record that closes a stage"),
    "sigma1": ("kPa", "axial net stress from wall forces"),
    "sigma3": ("kPa", "lateral net stress from wall forces"),
    "sigma1_contact": ("kPa", "axial stress from the Love-Weber contact average"),
    "sigma3_contact": ("kPa", "lateral stress from the Love-Weber contact average"),
    "p": ("kPa", "mean net stress (sigma1 + sigma3) / 2"),
    "q": ("kPa", "deviator stress sigma1 - sigma3"),
    "stress_ratio": ("1", "principal stress ratio sigma1 / sigma3"),
    "eps1": ("1", "axial strain, compression positive"),
    "eps3": ("1", "lateral strain, compression positive"),
    "epsv": ("1", "volumetric strain eps1 + eps3"),
    "e": ("1", "2D void ratio"),
    "P_s": ("N", "interparticle adhesive force per contact (seed Eq. 5)"),
    "suction": ("kPa", "matric suction (NaN in paper mode)"),
    "coordination": ("1", "particle-particle contacts per disc"),
    "coordination_mech": ("1", "mechanical coordination number, rattlers excluded"),
    "bridges": ("1", "capillary bridges across a gap per disc, 2 N_bridges / N (not contacts; 0 unless "
                     "material_capillary_range > 0)"),
    "fabric_anisotropy": ("1", "fabric anisotropy 2 (l1 - l2) / (l1 + l2) of contact normals"),
    "unbalanced_force": ("1", "mean |net force| / mean contact normal force"),
    "inertial_number": ("1", "inertial number eps_dot d_mean sqrt(rho / p)"),
    "kinetic_energy": ("J", "kinetic energy of the slab"),
    "rho_mean": ("1", "mean stability index |f_s| / (f_n tan phi) (seed Eq. 6)"),
    "max_overlap": ("1", "largest particle-particle overlap / smaller radius"),
    "end_reason": ("", f"what ended the record's stage: {end_reason_text()} (empty while the stage runs)"),
}
STRING_VARS = ("stage", "end_reason")
#: the value of a record variable in a file written before it existed (``from_dataset``; default "")
ADDED_VARS = {"bridges": 0.0}   # such files come from code without bridges
RECORD_COORDS = ("time", "eps1")   # coordinates of ``record``: what a record is plotted or aligned against
#: disc velocities of a snapshot: name -> (units, long_name); single precision (pictures, VTK export)
SNAP_VELOCITIES = {"vx": ("m/s", "disc velocity x"), "vy": ("m/s", "disc velocity y"),
                   "omega": ("rad/s", "disc angular velocity, counter-clockwise positive")}
SNAP_VELOCITY_DTYPE = np.float32
#: netCDF4 compression of every numeric variable (docs/results.md, "Compression")
COMPRESSION = {"zlib": True, "complevel": 4}
ANGLE_VARS = {
    "contact_normals": ("1", "contacts per orientation bin M(theta)"),
    "rho_by_angle": ("1", "mean stability index rho per orientation bin (seed Eq. 6)"),
}


class RecordBuffer:
    """Append-only store of records and snapshots; :meth:`dataset` builds the Dataset."""

    def __init__(self, n_angle_bins: int):
        self.n_angle_bins = n_angle_bins
        self.rows: list[dict] = []
        self.snapshots: list[dict] = []

    def __len__(self) -> int:
        return len(self.rows)

    def append(self, row: dict) -> None:
        self.rows.append(row)

    def close_stage(self, stage_index: int, reason: str) -> None:
        """Give every record of stage ``stage_index`` that has no end reason yet ``reason``."""
        for row in reversed(self.rows):
            if row["stage_index"] != stage_index:
                break
            if not row["end_reason"]:
                row["end_reason"] = reason

    def snapshot(self, label: str, pos, wall_pos, ci, cj, cfn, vel=None, omega=None) -> None:
        """Keep a picture of the specimen tied to the latest record (velocities NaN when not given)."""
        n = pos.shape[0]
        vel = np.full((n, 2), np.nan) if vel is None else vel
        omega = np.full(n, np.nan) if omega is None else omega
        self.snapshots.append({
            "record": len(self.rows) - 1, "label": label, "x": pos[:, 0].copy(), "y": pos[:, 1].copy(),
            "wall_pos": np.array(wall_pos, dtype=float), "ci": ci, "cj": cj, "fn": cfn,
            **_velocities(vel[:, 0], vel[:, 1], omega),
        })

    def dataset(self, radius, attrs: dict) -> xr.Dataset:
        bins = self.n_angle_bins
        angle = (np.arange(bins) + 0.5) * 180.0 / bins
        data = {}
        for name, (units, long_name) in RECORD_VARS.items():
            values = [r[name] for r in self.rows]
            arr = np.array(values, dtype=str if name in STRING_VARS else None)
            if name in STRING_VARS:
                arr = arr.astype(object)
            var_attrs = {"units": units, "long_name": long_name} if units else {"long_name": long_name}
            data[name] = ("record", arr, var_attrs)
        for name, (units, long_name) in ANGLE_VARS.items():
            arr = np.array([r[name] for r in self.rows]).reshape(len(self.rows), bins)
            data[name] = (("record", "angle"), arr, {"units": units, "long_name": long_name})
        data.update(self._snapshot_vars(radius))
        coords = {"angle": ("angle", angle, {"units": "degree", "long_name": "contact normal orientation bin centre"})}
        coords.update({name: data.pop(name) for name in RECORD_COORDS})
        return xr.Dataset(data, coords=coords, attrs={**cf_attrs(), "history": self.history(), **attrs})

    def history(self) -> str:
        """CF ``history``: the stages the records hold and what ended each (no clock time, so that a
        resumed cell writes what an uninterrupted one does)."""
        stages = {}
        for r in self.rows:
            stages[r["stage_index"]] = f"{r['stage_index']} {r['stage']} ({r['end_reason'] or 'running'})"
        return "TriaxialCell stages: " + ("; ".join(stages.values()) or "none")

    def _snapshot_vars(self, radius) -> dict:
        snaps = self.snapshots
        n_c = max([s["ci"].size for s in snaps], default=0)
        ci = np.full((len(snaps), n_c), -1, dtype=np.int64)
        cj = np.full((len(snaps), n_c), -1, dtype=np.int64)
        fn = np.full((len(snaps), n_c), np.nan)
        for k, s in enumerate(snaps):
            m = s["ci"].size
            ci[k, :m], cj[k, :m], fn[k, :m] = s["ci"], s["cj"], s["fn"]
        n = len(radius)
        return {
            "snapshot_record": ("snapshot", np.array([s["record"] for s in snaps], dtype=np.int64),
                                {"units": "1", "long_name": "record index of the snapshot"}),
            "snapshot_label": ("snapshot", np.array([s["label"] for s in snaps], dtype=object),
                               {"long_name": "snapshot label"}),
            "radius": ("particle", np.asarray(radius, dtype=float), {"units": "m", "long_name": "disc radius"}),
            "snap_x": (("snapshot", "particle"), np.array([s["x"] for s in snaps]).reshape(len(snaps), n),
                       {"units": "m", "long_name": "disc centre x"}),
            "snap_y": (("snapshot", "particle"), np.array([s["y"] for s in snaps]).reshape(len(snaps), n),
                       {"units": "m", "long_name": "disc centre y"}),
            "snap_wall_pos": (("snapshot", "wall"), np.array([s["wall_pos"] for s in snaps]).reshape(len(snaps), 4),
                              {"units": "m", "long_name": "wall positions [x_left, x_right, y_bottom, y_top]"}),
            **{f"snap_{k}": (("snapshot", "particle"), np.array([s[k] for s in snaps], SNAP_VELOCITY_DTYPE)
                             .reshape(len(snaps), n), {"units": u, "long_name": name})
               for k, (u, name) in SNAP_VELOCITIES.items()},
            "snap_contact_i": (("snapshot", "contact"), ci, {"units": "1", "long_name": "first disc of contact"}),
            "snap_contact_j": (("snapshot", "contact"), cj, {"units": "1", "long_name": "second disc of contact"}),
            "snap_contact_fn": (("snapshot", "contact"), fn,
                                {"units": "N", "long_name": "contact normal force f_n = N + P_s (seed Eq. 7)"}),
        }

    # -- round trip through a saved cell ------------------------------------------------------
    @classmethod
    def from_dataset(cls, ds: xr.Dataset) -> RecordBuffer:
        buf = cls(ds.sizes["angle"])
        for k in range(ds.sizes.get("record", 0)):
            row = {}
            for name in RECORD_VARS:
                if name not in ds:   # files written before the variable existed
                    row[name] = ADDED_VARS.get(name, "")
                    continue
                v = ds[name].values[k]
                row[name] = str(v) if name in STRING_VARS else v.item()
            for name in ANGLE_VARS:
                row[name] = ds[name].values[k].copy()
            buf.rows.append(row)
        for k in range(ds.sizes.get("snapshot", 0)):
            keep = ds["snap_contact_i"].values[k] >= 0
            buf.snapshots.append({
                "record": int(ds["snapshot_record"].values[k]), "label": str(ds["snapshot_label"].values[k]),
                "x": ds["snap_x"].values[k].copy(), "y": ds["snap_y"].values[k].copy(),
                "wall_pos": ds["snap_wall_pos"].values[k].copy(),
                "ci": ds["snap_contact_i"].values[k][keep], "cj": ds["snap_contact_j"].values[k][keep],
                "fn": ds["snap_contact_fn"].values[k][keep],
                **_velocities(*(ds[f"snap_{v}"].values[k] if f"snap_{v}" in ds else
                                np.full(ds.sizes["particle"], np.nan) for v in SNAP_VELOCITIES)),
            })
        return buf


def _velocities(vx, vy, omega) -> dict:
    return {k: np.asarray(v, dtype=SNAP_VELOCITY_DTYPE).copy() for k, v in zip(SNAP_VELOCITIES, (vx, vy, omega),
                                                                              strict=True)}


def encoding(ds: xr.Dataset) -> dict:
    """``to_netcdf`` encoding: :data:`COMPRESSION` for every numeric variable (strings are stored as
    variable-length text, which netCDF4 does not compress)."""
    return {name: dict(COMPRESSION) for name, v in ds.variables.items() if v.dtype.kind in "biuf"}
