"""The virtual triaxial cell: servo targets, adhesion stiffening, wetting collapse, stress
consistency, Eq. 4 convention, suction mapping, save/restore, bad input.

Small specimens (120-200 discs) at ``Fidelity.quick()``; each test builds its own cell from the
session's specimen so the tests stay independent.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
import xarray as xr

from dem_lab import Fidelity, Specimen, StageError, SuctionModel, TriaxialCell
from dem_lab.cell import bonding_stress, equilibrium
from dem_lab.cell.batch import drive_batch
from dem_lab.core import PAPER_R_M
from dem_lab.core import threading_layer as core_threading_layer

TOL = 0.01  # the stress tolerance the tests run the cell at
# a stage held for its duration ends at its target ("duration") or off it ("duration_off_target")
DURATION_ENDS = ("duration", "duration_off_target")


def held(reason: str) -> str:
    """``reason`` with both ends of a held duration as ``duration``."""
    return "duration" if reason in DURATION_ENDS else reason


@pytest.fixture(scope="module")
def specimen():
    # 300 discs: smaller specimens of this grading are jammed by the walls at e = 0.262 and show
    # no adhesion effect (measured: 160 discs kept e = 0.2620 to 500 kPa with P_s = 0 and 5 N)
    return Specimen.generate(n=300, seed=3)


def make_cell(specimen, **fid):
    fid.setdefault("stress_tol", TOL)
    return TriaxialCell(specimen, fidelity=Fidelity.quick(**fid), progress=False)


def end_records(ds, stage=None):
    sel = ds.where(ds.end_of_stage == 1, drop=True)
    return sel if stage is None else sel.where(sel.stage == stage, drop=True)


def assert_at_target(rec, sigma1, sigma3, tol=TOL):
    assert abs(float(rec.sigma1) - sigma1) <= tol * sigma1, (float(rec.sigma1), sigma1)
    assert abs(float(rec.sigma3) - sigma3) <= tol * sigma3, (float(rec.sigma3), sigma3)


# ------------------------------------------------------------------------- servo on every path
def test_servo_reaches_targets_on_every_path(specimen):
    cell = make_cell(specimen)
    cell.set_adhesion(2.0)
    cell.compress(p=50)
    assert_at_target(cell.results.isel(record=-1), 50, 50)
    cell.hold(stress_ratio=1.4, path="constant_p")
    assert_at_target(cell.results.isel(record=-1), 2 * 50 * 1.4 / 2.4, 2 * 50 / 2.4)
    cell.compress(p=40)
    cell.hold(stress_ratio=1.3, path="constant_sigma3")
    assert_at_target(cell.results.isel(record=-1), 1.3 * 40, 40)
    cell.load(sigma1=70, sigma3=45)
    assert_at_target(cell.results.isel(record=-1), 70, 45)


def test_shear_holds_the_path_variable(specimen):
    """constant_p keeps p, constant_sigma3 keeps sigma3, while the axial wall strains.

    Strain-controlled shear is not at equilibrium: the lateral servo follows with a lag. The
    measured mean deviation is 4-7 % at Fidelity.quick() (300-800 discs, 2026-12-14); the test
    bounds it at 10 % and checks that the un-held variable does move (the path is really held)."""
    for path in ("constant_p", "constant_sigma3"):
        cell = make_cell(specimen, record_interval=500)
        cell.compress(p=40)
        cell.shear(path=path, axial_strain=0.01)
        ds = cell.results.where(cell.results.stage == "shear", drop=True)
        held, free = (ds.p, ds.sigma3) if path == "constant_p" else (ds.sigma3, ds.p)
        assert float(np.mean(np.abs(held - 40.0))) < 0.10 * 40.0
        assert float(np.max(np.abs(free - 40.0))) > 0.15 * 40.0
        eps1_start = float(end_records(cell.results, "compress").eps1[-1])
        assert float(ds.eps1[-1]) - eps1_start == pytest.approx(0.01, rel=0.02)
        assert float(ds.stress_ratio.max()) > 1.2  # it was sheared


# ------------------------------------------------------------------------- physics of P_s
def test_adhesion_makes_the_specimen_stiffer(specimen):
    """Seed Fig. 6a: with P_s > 0 the void ratio stays higher at the same p below yield."""
    e = {}
    for p_s in (0.0, 5.0):
        cell = make_cell(specimen)
        cell.set_adhesion(p_s)
        cell.compress(p=10)
        e[p_s] = float(cell.results.e[-1])
    assert e[5.0] > e[0.0] + 0.01


def test_wetting_at_constant_p_collapses_at_constant_stress(specimen):
    """Seed Fig. 6b: releasing P_s at constant p reduces the volume; each increment ends at the
    target stress (record_interval is large, so every wet record is an increment end)."""
    cell = make_cell(specimen, record_interval=10**9)
    cell.set_adhesion(10.0)
    cell.compress(p=20)
    e_before = float(cell.results.e[-1])
    cell.wet(increments=4)
    ds = cell.results
    wet = ds.where(ds.stage == "wet", drop=True)
    assert wet.sizes["record"] == 4
    for k in range(4):
        assert_at_target(wet.isel(record=k), 20, 20)
    assert np.allclose(wet.P_s.values, [7.5, 5.0, 2.5, 0.0])
    assert float(wet.e[-1]) < e_before - 0.002
    assert list(ds.snapshot_label.values[-2:]) == ["start:wet", "end:wet"]


def test_wall_stress_equals_contact_stress_at_equilibrium(specimen):
    """Axial: equal within the stress tolerance (lateral walls are frictionless, so the axial
    wall stress is exactly the specimen's at rest). Lateral: within 5 % (platen friction)."""
    cell = make_cell(specimen)
    cell.set_adhesion(5.0)
    cell.compress(p=60)
    cell.hold(stress_ratio=1.5, path="constant_p")
    ends = end_records(cell.results)
    for k in range(2, ends.sizes["record"]):
        rec = ends.isel(record=k)
        assert float(rec.sigma1_contact) == pytest.approx(float(rec.sigma1), rel=TOL)
        assert float(rec.sigma3_contact) == pytest.approx(float(rec.sigma3), rel=0.05)


def test_eq4_turns_the_papers_forces_into_its_bonding_stresses():
    """Seed section 4.2: P_s = 5, 10, 20 N <-> sigma_s = 65, 130, 260 kPa at e = 0.262, with
    R_m = 3.5 mm, the mean of the two disc radii."""
    spec = Specimen.generate(n=300, seed=0)
    assert spec.mean_radius == pytest.approx(PAPER_R_M)
    for p_s, sigma in ((5, 65), (10, 130), (20, 260)):
        assert bonding_stress(p_s, spec.mean_radius, 0.262) == pytest.approx(sigma, rel=0.01)


def test_suction_maps_to_adhesion_through_the_hyperbola(specimen):
    cell = make_cell(specimen)
    p_s = cell.set_suction(147)
    model = SuctionModel()
    sigma0 = 147 / (model.a + model.b * 147)
    assert sigma0 == pytest.approx(65.0, rel=0.01)  # the documented default calibration
    e = float(cell.results.e[-1])
    assert p_s == pytest.approx(sigma0 * 1e3 * math.pi**2 * cell.r_m**2 * (1 + e) / 2)
    assert float(cell.results.suction[-1]) == 147
    assert cell.results.attrs["suction_P_s_mode"] == "fixed"


def test_wetting_in_suction_mode_releases_suction_to_zero(specimen):
    cell = make_cell(specimen, record_interval=10**9)
    cell.set_suction(100)
    cell.compress(p=20)
    cell.wet(increments=2)
    wet = cell.results.where(cell.results.stage == "wet", drop=True)
    assert wet.suction.values.tolist() == [50.0, 0.0]
    assert float(wet.P_s[-1]) == 0.0


# ------------------------------------------------------------------------- files
def test_results_round_trip_and_restore_continues_bit_identically_also_on_threads(specimen, tmp_path):
    """The restored cell continues on 2 threads (``threads`` is a performance setting, not saved)
    and still equals the original, which steps on the serial kernel, bit for bit."""
    cell = make_cell(specimen)
    cell.set_adhesion(5.0)
    cell.compress(p=30)
    cell.save(tmp_path / "run.nc")
    with xr.open_dataset(tmp_path / "run.nc", engine="netcdf4") as ds:
        stored = ds.load()
    xr.testing.assert_identical(stored.drop_vars([v for v in stored.data_vars if v.startswith("state_")])
                                .drop_attrs(deep=False), cell.results.drop_attrs(deep=False))
    for key, value in cell.results.attrs.items():
        assert stored.attrs[key] == value or (isinstance(value, float) and math.isnan(value))

    threads = min(2, numba.config.NUMBA_NUM_THREADS)
    restored = TriaxialCell.restore(tmp_path / "run.nc", progress=False, threads=threads)
    assert (cell.sim.threads, restored.sim.threads) == (None, threads)
    for c in (cell, restored):
        c.hold(stress_ratio=1.3, path="constant_p")
        c.wet(increments=2)
    np.testing.assert_array_equal(cell.sim.pos, restored.sim.pos)
    # the attrs say what the kernel ran on (the only attr a performance setting changes)
    assert cell.results.attrs["threading_layer"] == "serial"
    assert restored.results.attrs["threading_layer"] == restored.sim.threading_layer
    assert restored.sim.threading_layer in ("serial", core_threading_layer())
    xr.testing.assert_identical(cell.results, restored.results.assign_attrs(threading_layer="serial"))


def test_batched_driver_equals_cells_run_one_by_one(specimen):
    cells = [make_cell(specimen) for _ in range(2)] + [make_cell(Specimen.generate(n=100, seed=1))]
    alone = [make_cell(c.specimen) for c in cells]
    for c in cells + alone:
        c.set_adhesion(3.0)
    out = drive_batch(cells, [c.stage_steps("compress", p=25) for c in cells])
    assert out == [None, None, None]
    for c in alone:
        c.compress(p=25)
    for a, b in zip(cells, alone, strict=True):
        np.testing.assert_array_equal(a.sim.pos, b.sim.pos)


# ------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("call, match", [
    (lambda c: c.compress(p=-5), "p = -5"),
    (lambda c: c.compress(p=float("nan")), "p = nan"),
    (lambda c: c.set_suction(-1), "suction = -1"),
    (lambda c: c.set_suction(float("nan")), "suction = nan"),
    (lambda c: c.set_adhesion(-2), "P_s = -2"),
    (lambda c: c.wet(), "nothing to release"),
    (lambda c: c.hold(stress_ratio=1.5), "compress"),
    (lambda c: c.shear(path="constant_p"), "compress"),
    (lambda c: c.stage_steps("inflate"), "inflate"),
])
def test_bad_input_is_refused_with_the_value_named(specimen, call, match):
    cell = make_cell(specimen)
    with pytest.raises(ValueError, match=match):
        call(cell)


def test_cell_refuses_a_dt_unstable_for_dense_specimens(specimen):
    """The single-contact limit is not safe for a contact network: the cell refuses dt above
    network_dt_fraction x critical and accepts the paper's 2e-7 s (0.309 x critical)."""
    from dem_lab.cell.triaxial import network_dt_fraction

    make_cell(specimen, dt=2e-7)
    with pytest.raises(ValueError, match=r"dt = .* unstable for a dense specimen"):
        make_cell(specimen, dt_fraction=network_dt_fraction(0.0) * 1.05)
    with pytest.raises(ValueError, match="local_damping = 0.3"):
        make_cell(specimen, dt_fraction=0.3, local_damping=0.3)


def test_stress_ratio_below_one_and_unknown_path_refused(specimen):
    cell = make_cell(specimen)
    cell.compress(p=20)
    with pytest.raises(ValueError, match="stress_ratio = 0.8"):
        cell.hold(stress_ratio=0.8)
    with pytest.raises(ValueError, match="path = 'diagonal'"):
        cell.hold(stress_ratio=1.2, path="diagonal")


def test_unreachable_target_raises_and_keeps_records(specimen, tmp_path):
    """A step cap too small for the target: StageError names the stage and the target, the
    records so far stay in cell.results and in the autosave file."""
    cell = TriaxialCell(specimen, fidelity=Fidelity.quick(max_stage_steps=200), progress=False,
                        autosave=tmp_path / "auto.nc")
    cell.set_adhesion(1.0)
    restored = TriaxialCell.restore(tmp_path / "auto.nc", progress=False)  # autosaved after set_adhesion
    assert restored.sim.p_s == 1.0 and restored.stage_index == 0
    with pytest.raises(StageError, match=r"compress.*target sigma1 = 500 kPa"):
        cell.compress(p=500)
    n = cell.results.sizes["record"]
    assert n >= 2 and cell.results.stage.values[-1] == "compress"
    with xr.open_dataset(tmp_path / "auto.nc", engine="netcdf4") as ds:
        assert ds.sizes["record"] == n


# ------------------------------------------------------------------------- time-controlled stages
def _stage_rows(ds, kind):
    idx = ds.stage_index.values[ds.stage.values.astype(str) == kind]
    return [ds.isel(record=np.flatnonzero(ds.stage_index.values == i)) for i in np.unique(idx)]


def test_duration_stage_ends_at_its_duration_after_reaching_the_target(specimen):
    duration = 4e-4  # s of physical time
    cell = make_cell(specimen, servo_interval=20)
    cell.set_adhesion(2.0)
    cell.compress(p=20, duration=duration)
    ds = cell.results
    rec = ds.isel(record=-1)
    at_target = equilibrium.stresses_at_target(*cell.measure.servo_stresses(), cell.target, TOL)
    assert str(rec.end_reason.values) == ("duration" if at_target else "duration_off_target")
    sim = cell.sim
    hold = duration * math.sqrt(sim.mass_scale)   # physical time -> simulated time under density scaling
    interval = cell.fidelity.servo_interval * sim.dt
    # the same stage to equilibrium follows the same trajectory up to the hold's end: the time at
    # which its servo first reads the stresses within tolerance is when the hold began
    eq = make_cell(specimen, servo_interval=20)
    eq.compiled_loop = False  # driven here interval by interval (the Python loop's requests)
    eq.set_adhesion(2.0)
    steps = eq.compress.steps(eq, p=20)
    n = next(steps)
    reached = None
    while reached is None:
        eq.sim.run(n)
        n = steps.send(None)
        if eq._stresses_at_target():
            reached = eq.sim.time
    end = float(rec.time)
    assert reached + hold - 0.5 * sim.dt <= end <= reached + hold + interval + 0.5 * sim.dt
    assert end - reached > 0.9 * hold


def test_every_record_says_what_ended_its_stage(specimen):
    cell = make_cell(specimen, wet_increments=2)
    cell.set_adhesion(2.0)
    cell.compress(p=10)
    cell.compress(p=20, duration=2e-4)
    cell.wet(duration=2e-4)
    cell.shear("constant_p", axial_strain=0.002)
    ds = cell.results
    by_stage = {str(ds.stage.values[k]): set() for k in range(ds.sizes["record"])}
    for k in range(ds.sizes["record"]):
        by_stage[str(ds.stage.values[k])].add((int(ds.stage_index.values[k]), held(str(ds.end_reason.values[k]))))
    assert by_stage["set_adhesion"] == {(0, "set")}
    assert by_stage["compress"] == {(1, "equilibrium"), (2, "duration")}
    assert by_stage["wet"] == {(3, "duration")}
    assert by_stage["shear"] == {(4, "strain")}


def test_cell_stage_duration_is_the_default_and_equilibrium_overrides_it(specimen, tmp_path):
    cell = TriaxialCell(specimen, fidelity=Fidelity.quick(stress_tol=TOL), progress=False, stage_duration=2e-4)
    cell.compress(p=10)
    cell.compress(p=12, duration="equilibrium")
    reasons = [held(str(r)) for r in end_records(cell.results).end_reason.values]
    assert reasons == ["duration", "equilibrium"]
    cell.save(tmp_path / "c.nc")
    again = TriaxialCell.restore(tmp_path / "c.nc")
    assert again.stage_duration == 2e-4
    again.compress(p=15)
    assert str(again.results.end_reason.values[-1]) in DURATION_ENDS


def test_equilibrium_control_is_unchanged_by_the_duration_option(specimen):
    a = make_cell(specimen)
    b = TriaxialCell(specimen, fidelity=Fidelity.quick(stress_tol=TOL), progress=False, stage_duration=None)
    for cell in (a, b):
        cell.set_adhesion(2.0)
        cell.compress(p=20)
        cell.compress(p=30, duration="equilibrium")
    assert np.array_equal(a.sim.pos, b.sim.pos)
    assert a.sim.step_count == b.sim.step_count


@pytest.mark.parametrize("value", [0, -1e-3, math.nan, math.inf, True, "1 ms"])
def test_bad_duration_is_refused_with_the_value_named(specimen, value):
    cell = make_cell(specimen)
    with pytest.raises(ValueError, match="duration"):
        cell.compress(p=10, duration=value)


def test_duration_beyond_the_step_cap_is_refused_before_running(specimen):
    cell = make_cell(specimen, max_stage_steps=1000)
    with pytest.raises(ValueError, match="max_stage_steps"):
        cell.compress(p=10, duration=1.0)
    assert cell.sim.step_count == 0
