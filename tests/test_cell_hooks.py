"""Hooks of the cell (``on_record``, ``every_n_steps``): when they run, what they see, that they
cannot change the run, and what an exception in one does.

The session's 120-disc specimen at ``Fidelity.quick()``, compressed to 30 kPa and sheared by
0.2 % (a few thousand DEM steps).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import xarray as xr

from dem_lab import Fidelity, HookError, StageError, TriaxialCell
from dem_lab.bounds import InputError
from dem_lab.cell.batch import drive_batch
from dem_lab.cell.hooks import RECORD_NUMBERS

RECORD_INTERVAL = 200  # DEM steps between records: several records per stage


def fidelity():
    return Fidelity.quick(record_interval=RECORD_INTERVAL)


def make_cell(specimen, **hooks):
    return TriaxialCell(specimen, fidelity=fidelity(), progress=False, **hooks)


def run_programme(cell):
    cell.set_adhesion(2.0)
    cell.compress(p=30)
    cell.shear(axial_strain=0.002)


def row(ds, k) -> dict:
    return {name: float(ds[name].values[k]) for name in RECORD_NUMBERS}


def same(a: dict, b: dict) -> bool:
    """Equal dicts of floats, NaN equal to NaN (suction is NaN in paper mode)."""
    return a.keys() == b.keys() and all(x == b[k] or (math.isnan(x) and math.isnan(b[k])) for k, x in a.items())


def test_on_record_runs_once_per_record_with_that_records_values(small_specimen):
    seen = []
    cell = make_cell(small_specimen, on_record=lambda view: seen.append(view))
    run_programme(cell)
    ds = cell.results
    assert ds.sizes["record"] > 6   # the programme made several records in each stepping stage
    assert len(seen) == ds.sizes["record"]
    for k, view in enumerate(seen):
        assert same(dict(view.record), row(ds, k)), k
        assert view.step == int(ds.step[k])
        assert view.stage == str(ds.stage.values[k]) and view.stage_index == int(ds.stage_index[k])


def test_on_record_sees_the_last_row_of_the_results_when_it_runs(small_specimen):
    checked = []

    def hook(view):
        last = cell.results.isel(record=-1)
        assert same(dict(view.record), {name: float(last[name]) for name in RECORD_NUMBERS})
        assert np.array_equal(view.positions, cell.sim.pos) and np.array_equal(view.wall_pos, cell.sim.wall_pos)
        checked.append(view.step)
    cell = make_cell(small_specimen, on_record=hook)
    cell.set_adhesion(2.0)
    cell.compress(p=30)
    assert len(checked) == cell.results.sizes["record"]


def expected_every_steps(n, interval, last_step):
    """The first servo update at or after each multiple of ``n``: every stage steps in chunks of
    ``interval`` from step 0, so the updates are at the multiples of ``interval``."""
    updates = np.arange(interval, last_step + 1, interval)
    firsts = [updates[updates >= m * n][0] for m in range(1, last_step // n + 1) if updates[-1] >= m * n]
    return sorted(set(int(s) for s in firsts))


@pytest.mark.parametrize("n", [70, 3 * Fidelity.quick().servo_interval, 1])
def test_every_n_steps_runs_at_the_first_servo_update_at_or_after_each_multiple(small_specimen, n):
    steps = []
    cell = make_cell(small_specimen, every_n_steps=(n, lambda view: steps.append(view.step)))
    run_programme(cell)
    interval, last = cell.fidelity.servo_interval, cell.sim.step_count
    assert last % interval == 0
    assert steps == expected_every_steps(n, interval, last)
    if n % interval == 0:   # a multiple of the servo interval: exactly on the multiples of n
        assert steps == list(range(n, last + 1, n))
    if n < interval:        # at most once per servo update
        assert steps == list(range(interval, last + 1, interval))


def test_restored_cell_runs_every_n_steps_where_the_original_would(small_specimen, tmp_path):
    n = 90
    original = []
    cell = make_cell(small_specimen, every_n_steps=(n, lambda view: original.append(view.step)))
    cell.set_adhesion(2.0)
    cell.compress(p=30)
    cell.save(tmp_path / "cell.nc")
    saved_at = cell.sim.step_count
    cell.shear(axial_strain=0.002)
    restored = []
    again = TriaxialCell.restore(tmp_path / "cell.nc", progress=False,
                                 every_n_steps=(n, lambda view: restored.append(view.step)))
    again.shear(axial_strain=0.002)
    assert restored == [s for s in original if s > saved_at] and len(restored) > 10
    xr.testing.assert_identical(again.results, cell.results)


def test_results_are_bit_identical_with_and_without_hooks(small_specimen):
    plain = make_cell(small_specimen)
    run_programme(plain)
    sums = []

    def look(view):   # reads everything the view offers
        sums.append(view.positions.sum() + view.velocities.sum() + view.contact_fn.sum() + sum(view.record.values()))
    hooked = make_cell(small_specimen, on_record=look, every_n_steps=(50, look))
    run_programme(hooked)
    assert len(sums) > hooked.results.sizes["record"]
    xr.testing.assert_identical(hooked.results, plain.results)
    for name in ("pos", "vel", "omega", "wall_pos", "wall_vel"):
        assert np.array_equal(getattr(hooked.sim, name), getattr(plain.sim, name)), name


def test_the_view_cannot_be_written_nor_shares_memory_with_the_simulation(small_specimen):
    arrays = ("positions", "velocities", "omega", "radii", "wall_pos", "contact_i", "contact_j", "contact_fn",
              "contact_ft")
    tried = []

    def hook(view):
        for name in arrays:
            a = getattr(view, name)
            with pytest.raises(ValueError, match="read-only"):
                a[...] = 0
            for target in (cell.sim.pos, cell.sim.vel, cell.sim.omega, cell.sim.radius, cell.sim.wall_pos,
                           cell.sim.contacts.pair_i, cell.sim.contacts.pair_fn):
                assert not np.shares_memory(a, target), name
        with pytest.raises(TypeError):
            view.record["p"] = 0.0
        with pytest.raises(dataclasses.FrozenInstanceError):
            view.step = 0
        tried.append(view.contact_i.size)
    cell = make_cell(small_specimen, on_record=hook)
    cell.set_adhesion(2.0)
    cell.compress(p=30)
    assert len(tried) == cell.results.sizes["record"]
    assert tried[0] == 0 and min(tried[1:]) > 100   # no contact table before the first step; then contacts


@pytest.mark.parametrize("which", ["on_record", "every_n_steps"])
def test_an_error_in_a_hook_stops_the_stage_keeps_the_records_and_names_hook_and_step(small_specimen, tmp_path, which):
    reference = make_cell(small_specimen)
    run_programme(reference)
    ref = reference.results
    fail_after = 1000   # DEM steps: inside the shear stage
    armed = [True]

    def flaky_probe(view):
        if armed[0] and view.step >= fail_after:
            raise ZeroDivisionError("probe divided by zero")
    hooks = {"on_record": flaky_probe} if which == "on_record" else {"every_n_steps": (100, flaky_probe)}
    cell = TriaxialCell(small_specimen, fidelity=fidelity(), progress=False, autosave=tmp_path / "auto.nc", **hooks)
    cell.set_adhesion(2.0)
    cell.compress(p=30)
    assert cell.sim.step_count < fail_after   # the failure is in the next stage
    with pytest.raises(HookError, match=rf"{which} hook .*flaky_probe raised ZeroDivisionError: probe divided by "
                                        rf"zero at step \d+ .*stage 2 \(shear\)") as err:
        cell.shear(axial_strain=0.002)
    assert isinstance(err.value, StageError)
    assert isinstance(err.value.__cause__, ZeroDivisionError)
    step = err.value.step
    assert err.value.hook == which and f"at step {step} " in str(err.value)
    # the stage stopped at the first chance from fail_after on: the next record, or the multiple of 100 steps
    first_chance = int(ref.step.where(ref.step >= fail_after, drop=True).min()) if which == "on_record" else fail_after
    assert step == first_chance == cell.sim.step_count
    ds = cell.results
    k = ds.sizes["record"]
    assert int(ds.step[-1]) <= step < int(ref.step[-1])
    for i in range(k):   # the records kept are those the run without hooks made up to there
        assert same(row(ds, i), row(ref, i)), i
    shear = ds.where(ds.stage == "shear", drop=True)
    assert shear.sizes["record"] > 0 and set(shear.end_reason.values) == {"hook_error"}
    assert set(ds.where(ds.stage == "compress", drop=True).end_reason.values) == {"equilibrium"}
    # the autosave has the same records, and the cell can still be saved and restored
    xr.testing.assert_identical(TriaxialCell.restore(tmp_path / "auto.nc").results, ds)
    cell.save(tmp_path / "after.nc")
    xr.testing.assert_identical(TriaxialCell.restore(tmp_path / "after.nc").results, ds)
    # and it takes further stages
    armed[0] = False
    cell.compress(p=30)
    assert str(cell.results.end_reason.values[-1]) == "equilibrium" and cell.stage_index == 3


def test_batched_driver_hands_back_a_hook_error_in_its_cells_place(small_specimen):
    def fail(view):
        raise RuntimeError("no")
    cells = [make_cell(small_specimen), make_cell(small_specimen, every_n_steps=(100, fail))]
    for cell in cells:
        cell.set_adhesion(2.0)
    out = drive_batch(cells, [cell.stage_steps("compress", p=30) for cell in cells])
    assert out[0] is None and isinstance(out[1], HookError) and out[1].step == 100
    assert cells[1].sim.step_count == 100 < cells[0].sim.step_count
    assert str(cells[0].results.end_reason.values[-1]) == "equilibrium"
    assert str(cells[1].results.end_reason.values[-1]) == "set"   # no record in compress before step 100


def ok(view):
    pass


@pytest.mark.parametrize("kwargs, match", [
    ({"on_record": 3}, r"on_record = 3: must be a callable"),
    ({"on_record": "print"}, r"on_record = 'print': must be a callable"),
    ({"every_n_steps": ok}, r"every_n_steps = <function ok .*: must be a pair \(n, callable\)"),
    ({"every_n_steps": (10,)}, r"every_n_steps = \(10,\): must be a pair"),
    ({"every_n_steps": (0, ok)}, r"every_n_steps n \(DEM steps\) = 0: must be an integer in \[1, "),
    ({"every_n_steps": (2.0, ok)}, r"every_n_steps n \(DEM steps\) = 2.0: .*\(not a float\)"),
    ({"every_n_steps": (True, ok)}, r"every_n_steps n \(DEM steps\) = True: a boolean is not a number"),
    ({"every_n_steps": (10, None)}, r"every_n_steps hook = None: must be a callable"),
    ({"every_n_steps": (10, 5)}, r"every_n_steps hook = 5: must be a callable"),
])
def test_bad_hook_arguments_are_refused_with_the_value_named(small_specimen, kwargs, match):
    with pytest.raises(InputError, match=match):
        make_cell(small_specimen, **kwargs)
