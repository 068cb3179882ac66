"""Recording a cell: one row of measurements per record, pictures of the specimen, result attrs.

A record (docs/results.md) holds the cell's measurements (``CellMeasurements``) at one step:
wall and contact stresses, ``p = (sigma1 + sigma3) / 2``, ``q = sigma1 - sigma3``, strains with
``epsv = eps1 + eps3``, void ratio, ``P_s`` and suction, coordination (``2 N_pp / N`` and the
mechanical coordination without rattlers; capillary bridges across a gap apart), fabric anisotropy,
unbalanced force, inertial number, kinetic energy, the mean stability index ``rho`` (seed Eq. 6) and
the contact-normal and ``rho`` histograms. Rows and snapshots go into the cell's ``RecordBuffer``.
"""

from __future__ import annotations

import json
import math

import numpy as np

from .. import __version__
from ..core.measure import fabric_anisotropy, mechanical_coordination

THICKNESS_CONVENTION = (
    "2D slab of out-of-plane thickness material_thickness (m): contact stiffness and damping = "
    "Table I value (per unit length) x thickness; disc mass = density pi r^2 thickness; P_s in N per "
    "contact; stress = wall force / (wall length x thickness). Default thickness pi R_m makes the 2D "
    "mean-field bonding stress equal seed Eq. 4 at coordination 4."
)


class Recorder:
    """Appends the records and snapshots of a cell's ``view`` (``CellMeasurements``) to ``records``
    (``RecordBuffer``)."""

    def __init__(self, view, records):
        self.view = view
        self.records = records

    def record(self, stage: str, stage_index: int, suction: float, end: bool = False, reason: str = "") -> None:
        """Append a record of the current state; ``end`` closes stage ``stage_index`` and gives every
        record of it ``reason``."""
        view, sim = self.view, self.view.sim
        net = view.network()
        c1, c3 = view.contact_stresses(net)
        s1, s3 = view.stresses()
        eps1, eps3 = view.strains()
        p = 0.5 * (s1 + s3)
        with np.errstate(invalid="ignore", divide="ignore"):
            rho_by_angle = np.where(net.rho_count > 0, net.rho_sum / np.maximum(net.rho_count, 1), np.nan)
        self.records.append({
            "time": sim.time, "step": sim.step_count, "stage": stage, "stage_index": stage_index,
            "end_of_stage": int(end), "sigma1": s1, "sigma3": s3,
            "sigma1_contact": c1, "sigma3_contact": c3,
            "p": p, "q": s1 - s3, "stress_ratio": s1 / s3 if s3 > 0 else math.nan,
            "eps1": eps1, "eps3": eps3, "epsv": eps1 + eps3, "e": view.void_ratio(), "P_s": sim.p_s,
            "suction": suction, "coordination": 2.0 * net.n_pp / sim.n,
            "coordination_mech": mechanical_coordination(net.per_disc), "bridges": 2.0 * net.n_bridges / sim.n,
            "fabric_anisotropy": fabric_anisotropy(net.fabric), "unbalanced_force": view.unbalanced(),
            "inertial_number": view.inertial_number(p), "kinetic_energy": sim.kinetic_energy(),
            "rho_mean": net.rho_total / net.rho_n if net.rho_n else math.nan, "max_overlap": view.max_overlap(),
            "contact_normals": net.normals, "rho_by_angle": rho_by_angle, "end_reason": "",
        })
        if end:
            self.records.close_stage(stage_index, reason)

    def snapshot(self, label: str) -> None:
        """Keep a picture of the specimen (centres, velocities, walls, touching pairs with ``f_n = N + P_s``)."""
        sim = self.view.sim
        c = sim.contacts
        act = sim.active_pairs()
        self.records.snapshot(label, self.view.pictured_positions(), self.view.box(), c.pair_i[act].copy(),
                              c.pair_j[act].copy(),
                              c.pair_fn[act] + sim.p_s, vel=sim.vel, omega=sim.omega)


def result_attrs(cell) -> dict:
    """The attrs of a cell's results: everything needed to reproduce the run (docs/results.md)."""
    attrs = {
        "title": "dem-lab virtual triaxial cell results", "dem_lab_version": __version__,
        "seed": int(cell.specimen.info.get("seed", -1)), "thickness_convention": THICKNESS_CONVENTION,
        "R_m": cell.r_m, "R_m_units": "m", "dt": cell.sim.dt, "dt_critical": cell.sim.dt_critical,
        "suction_a": cell.suction_model.a, "suction_b": cell.suction_model.b, "suction_b_units": "1/kPa",
        "suction_model": "sigma_0(s) = s / (a + b s) (kPa); P_s = pi^2 R_m^2 (1 + e) sigma_0 / 2 (seed Eq. 4)",
        "suction_P_s_mode": "tracks_e" if cell.track_void_ratio else "fixed",
        "suction_track_void_ratio": int(cell.track_void_ratio),
        "stage_duration": math.nan if cell.stage_duration is None else cell.stage_duration,
        "stage_duration_units": "s of physical time (NaN: stages end at equilibrium)",
        **cell.specimen.bounded_by.initial_attrs(cell.specimen.shape),
        "specimen_json": json.dumps(cell.specimen.info),
        "axes": "axial = vertical y (sigma1, eps1); lateral = horizontal x (sigma3, eps3); compression positive",
        "threading_layer": cell.sim.threading_layer,
        "threading_layer_note": "what the step kernel ran on when this was written: serial (the calling thread) "
                                "or Numba's threading layer; results are bit-identical on any",
    }
    attrs.update(cell.material.to_attrs())
    attrs.update(cell.fidelity.to_attrs())
    attrs.update({f"specimen_{k}": v for k, v in cell.specimen.info.items()})
    return attrs

