"""Constant-volume shear, ``shear(path="constant_volume")``: eps_v stays put while q evolves.

Scene: 150-disc specimens of the paper's grading (seed 5), Table I, ``Fidelity.quick``, between walls
and in a periodic cell, compressed to 40 kPa and sheared to 2 % axial strain at 2 /s.
"""

from __future__ import annotations

import numpy as np
import pytest
from dem_lab.paths import parse_programme

from dem_lab import Fidelity, Specimen, TriaxialCell

P = 40.0          # kPa
STRAIN = 0.02     # axial strain of the shear stage
EPSV_TOL = 1e-9   # the slaved lateral strain keeps eps_v to rounding (servo.slaved_width)


@pytest.fixture(scope="module", params=["walls", "periodic"])
def sheared(request):
    cell = TriaxialCell(Specimen.generate(n=150, seed=5, boundary=request.param),
                        fidelity=Fidelity.quick(stress_tol=0.01, record_interval=100), progress=False)
    cell.compress(p=P)
    start = cell.results.isel(record=-1)
    cell.shear(path="constant_volume", axial_strain=STRAIN, strain_rate=2.0)
    ds = cell.results
    return start, ds.where(ds.stage == "shear", drop=True)


def test_eps_v_stays_at_its_start_value(sheared):
    start, shear = sheared
    assert shear.sizes["record"] > 20
    drift = np.abs(shear.epsv.values - float(start.epsv))
    assert drift.max() < EPSV_TOL, drift.max()


def test_the_axial_strain_is_applied_and_the_lateral_strain_follows(sheared):
    start, shear = sheared
    deps1 = shear.eps1.values - float(start.eps1)
    deps3 = shear.eps3.values - float(start.eps3)
    assert deps1[-1] == pytest.approx(STRAIN, rel=0.02)
    np.testing.assert_allclose(deps3, -deps1, atol=EPSV_TOL)   # naive: eps_v = eps1 + eps3 held


def test_q_evolves_substantially(sheared):
    """The deviator rises from the isotropic state by far more than the servo's noise at 40 kPa."""
    start, shear = sheared
    assert abs(float(start.q)) < 0.05 * P
    assert float(shear.q.max()) - float(start.q) > 0.5 * P


def test_constant_volume_refuses_a_held_stress_and_the_programme_accepts_the_path():
    cell = TriaxialCell(Specimen.generate(n=80, seed=0), fidelity=Fidelity.quick(), progress=False)
    cell.target = {"sigma1": 10.0, "sigma3": 10.0}
    with pytest.raises(ValueError, match="p = 50 kPa: does not apply on path 'constant_volume'"):
        cell.shear(path="constant_volume", axial_strain=0.01, p=50)
    prog = parse_programme("""
[[test]]
id = "cv"
figures = "x"
stages = [{ stage = "compress", p_kPa = 40 }, { stage = "shear", path = "constant_volume", axial_strain = 0.05 }]
""")
    assert prog.tests[0].attrs["path"] == "constant_volume"
    assert prog.tests[0].stages[-1].kwargs == {"path": "constant_volume", "axial_strain": 0.05}
