"""Specimen preparations (dem_lab.preparation) and constant-rate loading (compress with inertial_number)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dem_lab.bounds import InputError
from dem_lab.cell import Fidelity, TriaxialCell
from dem_lab.preparation import compact, library_name
from dem_lab.specimen import Specimen


def test_friction_compacted_specimen_reaches_its_target_e0():
    """Acceptance: the friction-compacted specimen is at its target e0 within 0.005, and was made loose,
    compacted with the compaction friction (recorded) and no adhesion."""
    e0, n, boundary = 0.262, 100, "periodic"
    spec = Specimen.paper(n=n, seed=1, e0=e0, boundary=boundary, preparation="friction", cache=False)
    assert spec.boundary == boundary and spec.n == n
    assert abs(spec.void_ratio - e0) <= 0.005
    info = spec.info
    assert info["preparation"] == "friction" and info["compaction_friction_deg"] == 36.0
    assert info["compaction_P_s"] == 0.0 and info["e_loose"] > e0 + 0.07
    # the discs moved: it is not the loose assembly rescaled
    loose = Specimen.generate(n=n, seed=1, e0=info["e_loose"], boundary=boundary)
    scale = math.sqrt(spec.area / loose.area)
    assert np.max(np.abs(spec.pos - loose.pos * scale)) > 1e-4


def test_walled_compaction_reaches_e0():
    """Between walls (150 discs jam against the walls near 0.262, so a looser target; a faster compaction)."""
    loose = Specimen.generate(n=150, seed=1, e0=0.37)
    spec = compact(loose, 0.30, 36.0, inertial_number=1e-2)
    assert spec.boundary == "walls" and abs(spec.void_ratio - 0.30) <= 0.005
    assert spec.wall_pos[1] < loose.wall_pos[1] and spec.info["compaction_friction_deg"] == 36.0


def test_moist_compaction_uses_adhesion_and_reaches_e0():
    spec = Specimen.paper(n=100, seed=2, e0=0.262, boundary="periodic", preparation="moist", cache=False)
    assert abs(spec.void_ratio - 0.262) <= 0.005
    assert spec.info["compaction_P_s"] == 20.0 and spec.info["compaction_friction_deg"] == 16.0


def test_compaction_that_jams_before_e0_names_what_it_reached():
    loose = Specimen.generate(n=100, seed=0, e0=0.34, boundary="periodic")
    with pytest.raises(RuntimeError, match=r"e0 = 0.18 .*36 deg.*kPa > 50 kPa at e = 0\.\d+"):
        compact(loose, 0.18, 36.0)


def test_random_preparation_is_the_library_default(tmp_path, monkeypatch):
    """The default keeps its cache name and its specimen bit for bit; a compacted one gets its own file."""
    monkeypatch.setenv("DEM_LAB_SPECIMENS", str(tmp_path))
    a = Specimen.paper(n=100, seed=4, boundary="periodic")
    b = Specimen.paper(n=100, seed=4, boundary="periodic", preparation="random")
    fresh = Specimen.generate(n=100, seed=4, boundary="periodic")
    np.testing.assert_array_equal(a.pos, fresh.pos)
    np.testing.assert_array_equal(b.pos, fresh.pos)
    assert [p.name for p in tmp_path.glob("*.nc")] == ["paper_periodic-random-jacobi-v1_periodic_n100_e0.2620_seed4.nc"]
    assert library_name(100, 4, 0.262, "periodic", "friction", 36.0, 0.0) != \
        "paper_periodic-random-jacobi-v1_periodic_n100_e0.2620_seed4.nc"
    with pytest.raises(InputError, match="preparation = 'wet'"):
        Specimen.paper(n=100, seed=4, boundary="periodic", preparation="wet")
    with pytest.raises(ValueError, match="apply to preparation"):
        Specimen.paper(n=100, seed=4, boundary="periodic", compaction_friction_deg=30.0)


@pytest.mark.parametrize("boundary", ["periodic", "walls"])
def test_constant_rate_stage_holds_its_inertial_number(boundary):
    """Acceptance: the strain rate measured from the records' strains (a naive finite difference), stated
    as I = eps_dot d_mean sqrt(rho / p) at the target stress, is the requested I within 10 % on both axes,
    and the stage ends when it reaches its stress."""
    if boundary == "periodic":
        spec = compact(Specimen.generate(n=100, seed=0, e0=0.34, boundary="periodic"), 0.262, 36.0,
                       inertial_number=1e-2)
    else:
        spec = compact(Specimen.generate(n=150, seed=0, e0=0.37), 0.30, 36.0, inertial_number=1e-2)
    fid = Fidelity.quick(record_interval=200)
    cell = TriaxialCell(spec, fidelity=fid, progress=False)
    p, inertial = 10.0, 2e-3
    cell.compress(p, inertial_number=inertial)
    ds = cell.results
    stage = ds["stage_index"].values == cell.stage_index
    assert ds["end_reason"].values[stage][-1] == "stress"
    t, e1, e3 = (ds[k].values[stage][:-1] for k in ("time", "eps1", "eps3"))
    assert t.size >= 5
    rho = fid.mass_scale * cell.material.density
    d_mean = float(np.mean(2.0 * spec.radius))
    for eps in (e1, e3):
        # ln strain rate of a side of length l0 (1 - eps): d ln l / dt
        rate = -np.diff(np.log1p(-eps)) / np.diff(t)
        measured = rate * d_mean * math.sqrt(rho / (p * 1e3))
        np.testing.assert_allclose(measured, inertial, rtol=0.10)
    assert 0.5 * sum(cell.measure.servo_stresses()) > 0.5 * p   # it got there, not a spike at the start


def test_constant_rate_refuses_a_duration():
    cell = TriaxialCell(Specimen.generate(n=80, seed=0, boundary="periodic"), fidelity=Fidelity.quick(),
                        progress=False)
    with pytest.raises(ValueError, match="constant-rate stage ends when it reaches its stress"):
        cell.compress(10.0, duration=0.001, inertial_number=1e-3)
    with pytest.raises(InputError, match="inertial_number"):
        cell.compress(10.0, inertial_number=2.0)
