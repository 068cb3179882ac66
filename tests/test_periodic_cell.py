"""The triaxial cell on a doubly periodic cell (``TriaxialCell`` on a ``Specimen`` with
``boundary="periodic"``; docs/physics.md, "Periodic cell").

Scene: a 150-disc periodic specimen of the paper's grading (seed 5), Table I, ``Fidelity.quick`` at
``stress_tol = 0.01``, bonded with ``P_s = 5 N``, compressed to 20 kPa to equilibrium, saved, then
compressed to 40 kPa and held at a stress ratio of 1.3 on ``constant_p`` (each for 0.2 ms), wetted in
two increments (0.2 ms each) and sheared on ``constant_p`` to an axial strain of 0.005 at 0.5 1/s.

Tolerances: the stresses of the records against a plain numpy Love-Weber sum by brute-force nearest
image: 1e-9 relative; strains and void ratio against the cell-shape formulas: 1e-12; the servo's
reading at the end of a stress-controlled stage: ``stress_tol`` (1 %) of the target, as the cell's own
test (10 % at the end of a time-controlled stage, which reached it within 1 % and servoes on); the axial
strain of the shear against ``exp(-rate t)`` of the cell's side: 1e-9; the mean
``p`` of the shear records within 10 % of the target and every record within 25 % (the records read
the contact dashpots too; the walled cell on the same specimen size stays within 20 %), and so
``sigma3`` on ``constant_sigma3``; a restored cell against the original: identical.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr
from conftest import assert_same_results, git_archive
from naive import naive_cell_love_weber, naive_minimum_image

from dem_lab import Fidelity, Specimen, TriaxialCell, bounds
from dem_lab.boundary import PERIODIC
from dem_lab.cell import equilibrium
from dem_lab.cell.batch import drive_batch
from dem_lab.core import Material, PeriodicSimulation, periodic
from dem_lab.specimen import PAPER_E0

SHEAR_RATE = 0.5  # 1/s
BRANCH_POINT = "f40575b"  # the core's periodic cell, before the triaxial cell ran on it


def make_cell(specimen, **kw):
    return TriaxialCell(specimen, fidelity=Fidelity.quick(stress_tol=0.01), progress=False, **kw)


def rest_of_programme(cell):
    """What the scene's cell runs after the save."""
    cell.compress(p=40, duration=2e-4)
    cell.hold(stress_ratio=1.3, path="constant_p", duration=2e-4)
    cell.wet(increments=2, duration=2e-4)
    cell.shear("constant_p", axial_strain=0.005, strain_rate=SHEAR_RATE)


@pytest.fixture(scope="module")
def specimen():
    return Specimen.generate(n=150, seed=5, boundary="periodic")


@pytest.fixture(scope="module")
def run(specimen, tmp_path_factory):
    """The scene's cell after its whole programme, the file saved after the first compression, and what
    each stage ended with (servo reading, target, cell shape)."""
    cell = make_cell(specimen)
    ends = {}

    def note(name):
        ends[name] = {"servo": cell.measure.servo_stresses(), "target": dict(cell.target),
                      "h": cell.sim.cell_h.copy(), "time": cell.sim.time, "e": cell.measure.void_ratio()}

    cell.set_adhesion(5.0)
    cell.compress(p=20)
    note("compress20")
    saved = tmp_path_factory.mktemp("periodic_cell") / "cell.nc"
    cell.save(saved)
    cell.compress(p=40, duration=2e-4)
    note("compress40")
    cell.hold(stress_ratio=1.3, path="constant_p", duration=2e-4)
    note("hold")
    cell.wet(increments=2, duration=2e-4)
    note("wet")
    cell.shear("constant_p", axial_strain=0.005, strain_rate=SHEAR_RATE)
    note("shear")
    return cell, saved, ends


# ------------------------------------------------------------------------- the specimen
def test_periodic_specimen_has_the_paper_grading_and_e0(specimen):
    r = specimen.radius
    assert specimen.boundary == "periodic" and specimen.wall_pos is None
    assert set(np.round(r * 2e3, 9)) == {5.0, 9.0}
    small = np.sum(np.pi * r[r < 3e-3] ** 2) / specimen.solid_area
    assert abs(small - 0.6) < 0.03  # 3:2 by area, up to the rounding of the count of large discs
    h = specimen.cell
    assert h[0, 1] == h[1, 0] == 0.0 and math.isclose(h[0, 0], h[1, 1], rel_tol=1e-12)  # square
    assert abs(specimen.void_ratio - PAPER_E0) < 1e-12
    assert abs(np.linalg.det(h) / specimen.solid_area - 1.0 - PAPER_E0) < 1e-12
    # centres wrapped into the cell, overlaps (minimum image) below the relaxation tolerance
    assert np.all((specimen.pos >= 0.0) & (specimen.pos < np.diag(h)))
    worst = 0.0
    for i in range(specimen.n):
        d = np.array([naive_minimum_image(p - specimen.pos[i], h) for p in specimen.pos[i + 1:]]).reshape(-1, 2)
        worst = max(worst, float(np.max(r[i] + r[i + 1:] - np.linalg.norm(d, axis=1), initial=0.0)))
    assert worst < 1e-4 * r.min()
    assert specimen.info["boundary"] == "periodic" and specimen.info["protocol"] == "periodic-random-jacobi-v1"


def test_periodic_specimen_round_trips_and_old_files_load_as_walled(specimen, tmp_path):
    specimen.save(tmp_path / "p.nc")
    back = Specimen.load(tmp_path / "p.nc")
    assert back.boundary == "periodic" and back.wall_pos is None
    np.testing.assert_array_equal(back.cell, specimen.cell)
    np.testing.assert_array_equal(back.pos, specimen.pos)
    xr.testing.assert_identical(back.to_dataset(), specimen.to_dataset())
    walled = Specimen.generate(n=80, seed=0)
    ds = walled.to_dataset()
    assert "boundary" not in ds.attrs and "cell" not in ds  # a walled file is what it was
    ds.to_netcdf(tmp_path / "w.nc")
    old = Specimen.load(tmp_path / "w.nc")
    assert old.boundary == "walls" and old.cell is None
    np.testing.assert_array_equal(old.wall_pos, walled.wall_pos)


def test_library_names_periodic_specimens_apart(tmp_path, monkeypatch):
    monkeypatch.setenv("DEM_LAB_SPECIMENS", str(tmp_path))
    walled = Specimen.paper(n=80, seed=0)
    per = Specimen.paper(n=80, seed=0, boundary="periodic")
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["paper_periodic-random-jacobi-v1_periodic_n80_e0.2620_seed0.nc",
                     "paper_random-jacobi-v2_n80_e0.2620_seed0.nc"]
    assert Specimen.paper(n=80, seed=0, boundary="periodic").boundary == "periodic"
    np.testing.assert_array_equal(Specimen.paper(n=80, seed=0).pos, walled.pos)
    # the same radii draw as the walled specimen of that seed (the numbering differs with the positions)
    np.testing.assert_array_equal(np.sort(per.radius), np.sort(walled.radius))


def test_smallest_periodic_specimen_is_refused_below_the_bound():
    """38 discs: the bound (a cell 3 pair reaches wide after its sides shrink by 20 %); 37 is refused with
    an error naming both. The plain limit of the core: a cell of 24 discs is just wide enough, of 23 not."""
    with pytest.raises(bounds.BoundsError, match=r"n = 37 discs in a periodic cell.*smallest periodic specimen is 38"):
        Specimen.generate(n=37, seed=0, boundary="periodic")
    spec = Specimen.generate(n=bounds.PERIODIC_DISCS_MIN, seed=0, boundary="periodic")
    sim = PeriodicSimulation(spec.pos, spec.radius, spec.cell)
    assert 0.8 * min(periodic.cell_widths(sim.cell_h)) >= periodic.MIN_CELLS * sim.reach
    assert 0.8 * spec.cell[0, 0] * math.sqrt(37 / 38) < periodic.MIN_CELLS * sim.reach  # roughly: 37 would not
    for n, fits in ((24, True), (23, False)):
        radius = np.array([4.5e-3 if k < round(n / (1 + 1.5 * 1.8**2)) else 2.5e-3 for k in range(n)])
        side = math.sqrt((1 + PAPER_E0) * np.sum(np.pi * radius**2))
        pos = np.random.default_rng(0).uniform(0, side, (n, 2))
        if fits:
            PeriodicSimulation(pos, radius, (side, side))
        else:
            with pytest.raises(ValueError, match="pair reaches"):
                PeriodicSimulation(pos, radius, (side, side))


def test_boundary_argument_must_agree_with_the_specimen(specimen):
    assert make_cell(specimen, boundary="periodic").boundary == "periodic"
    with pytest.raises(ValueError, match=r"boundary = 'walls' disagrees with the specimen's boundary 'periodic'"):
        make_cell(specimen, boundary="walls")
    with pytest.raises(ValueError, match=r"boundary = 'periodic' disagrees with the specimen's boundary 'walls'"):
        make_cell(Specimen.generate(n=80, seed=0), boundary="periodic")
    with pytest.raises(ValueError, match="boundary = 'round'"):
        make_cell(specimen, boundary="round")


# ------------------------------------------------------------------------- stages
def test_stress_controlled_stages_reach_their_targets_with_love_weber_stresses(run):
    cell, _, ends = run
    r = cell.results
    assert r.attrs["boundary"] == "periodic"
    # an isotropic compress to equilibrium, then the time-controlled stages: the servo's reading at target
    stages = r.end_reason.values[r.end_of_stage.values == 1].astype(str).tolist()
    assert stages[:2] == ["set", "equilibrium"]
    # a time-controlled stage says whether the servo's reading is at its target when the duration ends
    tol = cell.fidelity.stress_tol
    for label, name in zip(stages[2:5], ("compress40", "hold", "wet"), strict=True):
        at = equilibrium.stresses_at_target(*ends[name]["servo"], ends[name]["target"], tol)
        assert label == ("duration" if at else "duration_off_target"), name
    # at equilibrium within stress_tol; a time-controlled stage held its target after first reaching it
    # (within stress_tol) and is still servoing at its end: within 10 %
    for name, tol in (("compress20", 0.01), ("compress40", 0.10), ("hold", 0.10), ("wet", 0.10)):
        s1, s3 = ends[name]["servo"]
        t = ends[name]["target"]
        assert abs(s1 - t["sigma1"]) <= tol * t["sigma1"] and abs(s3 - t["sigma3"]) <= tol * t["sigma3"], name
    assert ends["hold"]["target"]["sigma1"] / ends["hold"]["target"]["sigma3"] == pytest.approx(1.3)
    # the record closing the compression to equilibrium: the cell's (Love-Weber) stress at the target
    closing = r.where((r.stage == "compress") & (r.end_of_stage == 1), drop=True)
    assert abs(float(closing.sigma1[0]) - 20) <= 0.02 * 20 and abs(float(closing.sigma3[0]) - 20) <= 0.02 * 20
    assert abs(float(closing.p[0]) - 20) <= 0.01 * 20
    # the records' stresses are the cell's Love-Weber average: sigma = sigma_contact
    np.testing.assert_array_equal(r.sigma1.values, r.sigma1_contact.values)
    np.testing.assert_array_equal(r.sigma3.values, r.sigma3_contact.values)


def test_record_stress_is_the_love_weber_sum_over_the_cell(run):
    """The last record's stresses against numpy: ``-(1 / (A t)) sum f_i (x) d`` by the nearest image."""
    cell, _, _ = run
    sim, mat = cell.sim, cell.material
    lw, _ = naive_cell_love_weber(sim)
    sigma = -lw / (np.linalg.det(sim.cell_h) * mat.thickness) / 1e3
    r = cell.results
    np.testing.assert_allclose([r.sigma1.values[-1], r.sigma3.values[-1]], [sigma[1, 1], sigma[0, 0]], rtol=1e-9)


def test_strains_and_void_ratio_follow_the_cell_shape(run, specimen):
    cell, _, ends = run
    h0 = specimen.cell
    for name, end in ends.items():
        h = end["h"]
        assert h[0, 1] == h[1, 0] == 0.0, name  # the servo strains the cell, never shears it
    h = cell.sim.cell_h
    eps1, eps3 = cell.measure.strains()
    assert eps1 == (h0[1, 1] - h[1, 1]) / h0[1, 1] and eps3 == (h0[0, 0] - h[0, 0]) / h0[0, 0]
    assert cell.measure.void_ratio() == pytest.approx(np.linalg.det(h) / specimen.solid_area - 1, rel=1e-14)
    # every record: e = (1 + e0)(1 - eps1)(1 - eps3) - 1 for a rectangular cell
    r = cell.results
    want = (1 + specimen.void_ratio) * (1 - r.eps1.values) * (1 - r.eps3.values) - 1
    np.testing.assert_allclose(r.e.values, want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.epsv.values, r.eps1.values + r.eps3.values, rtol=0, atol=1e-15)


def test_wetting_releases_p_s_and_the_bonded_specimen_compacts(run):
    cell, _, ends = run
    r = cell.results
    wet = r.where(r.stage == "wet", drop=True)
    assert float(wet.P_s[-1]) == 0.0 and float(r.where(r.stage == "hold", drop=True).P_s[-1]) == 5.0
    assert ends["wet"]["e"] < ends["hold"]["e"] - 0.01  # collapse: the void ratio falls
    assert float(wet.eps1[-1]) > float(r.where(r.stage == "hold", drop=True).eps1[-1])


def test_shear_at_constant_p_strains_at_the_set_rate_and_holds_p(run):
    cell, _, ends = run
    r = cell.results
    shear = r.where(r.stage == "shear", drop=True)
    p_target = 0.5 * (ends["wet"]["target"]["sigma1"] + ends["wet"]["target"]["sigma3"])
    p = shear.p.values
    assert abs(p.mean() - p_target) <= 0.10 * p_target and np.all(np.abs(p - p_target) <= 0.25 * p_target)
    # the cell's side shrinks as exp(-rate t) at the set rate: eps1 from the stage's start
    h0 = cell.specimen.cell[1, 1]
    h_start = ends["wet"]["h"][1, 1]
    t = shear.time.values - ends["wet"]["time"]
    want = (h0 - h_start * np.exp(-SHEAR_RATE * t)) / h0
    np.testing.assert_allclose(shear.eps1.values, want, rtol=1e-9)
    assert float(shear.eps1[-1]) - (h0 - h_start) / h0 >= 0.005
    # the servo's lateral strain rate: the axis extends (sigma1 rose, p held)
    assert float(shear.eps3[-1]) < float(shear.eps3[0])
    np.testing.assert_allclose(shear.inertial_number.values[:-1] > 0, True)


def test_shear_at_constant_sigma3_holds_sigma3(specimen):
    cell = make_cell(specimen)
    cell.set_adhesion(5.0)
    cell.compress(p=30)
    cell.shear("constant_sigma3", axial_strain=0.006, strain_rate=SHEAR_RATE)
    shear = cell.results.where(cell.results.stage == "shear", drop=True)
    s3 = shear.sigma3.values
    assert abs(s3.mean() - 30) <= 3.0 and np.all(np.abs(s3 - 30) <= 7.5)
    assert float(shear.q[-1]) > 0  # the axial stress rose above the lateral
    assert cell.sim.cell_grad.tolist() == [[0.0, 0.0], [0.0, 0.0]]  # stopped at the stage's end


def test_snapshots_draw_the_centres_wrapped_into_the_cell(run):
    cell, _, _ = run
    r = cell.results
    x, y, box = r.snap_x.values, r.snap_y.values, r.snap_wall_pos.values
    assert np.all((x >= 0) & (x < box[:, 1:2]) & (y >= 0) & (y < box[:, 3:4]))
    np.testing.assert_array_equal(box[-1], [0.0, cell.sim.cell_h[0, 0], 0.0, cell.sim.cell_h[1, 1]])
    # the same centres as the simulation's, moved by whole cell vectors
    k = np.linalg.solve(cell.sim.cell_h, (cell.sim.pos - np.column_stack([x[-1], y[-1]])).T)
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)


# ------------------------------------------------------------------------- files and drivers
def test_restored_periodic_cell_continues_bit_identically(run):
    cell, saved, _ = run
    restored = TriaxialCell.restore(saved, progress=False)
    assert restored.boundary == "periodic" and isinstance(restored.sim, PeriodicSimulation)
    rest_of_programme(restored)
    xr.testing.assert_identical(cell.results, restored.results)
    for name in ("pos", "vel", "omega", "cell_h", "cell_grad", "cell_h_ref"):
        np.testing.assert_array_equal(getattr(cell.sim, name), getattr(restored.sim, name))


def test_batched_driver_equals_periodic_cells_run_one_by_one(specimen):
    other = Specimen.generate(n=100, seed=1, boundary="periodic")
    cells = [make_cell(specimen), make_cell(other)]
    alone = [make_cell(specimen), make_cell(other)]
    for c in cells + alone:
        c.set_adhesion(3.0)
    assert drive_batch(cells, [c.stage_steps("compress", p=25) for c in cells]) == [None, None]
    for c in alone:
        c.compress(p=25)
    for a, b in zip(cells, alone, strict=True):
        np.testing.assert_array_equal(a.sim.pos, b.sim.pos)
        np.testing.assert_array_equal(a.sim.cell_h, b.sim.cell_h)


def test_a_cell_shrinking_below_three_reaches_fails_with_a_stage_error():
    """The smallest specimen sheared far: the cell's side falls below 3 pair reaches and the stage
    stops with the core's error (recorded as ``failed``)."""
    from dem_lab.cell.triaxial import StageError

    cell = make_cell(Specimen.generate(n=bounds.PERIODIC_DISCS_MIN, seed=0, boundary="periodic"))
    cell.compress(p=10)
    with pytest.raises(StageError, match="pair reaches"):
        cell.shear("constant_sigma3", axial_strain=0.45, strain_rate=50.0)
    assert cell.results.end_reason.values[-1] == "failed"
    assert Material().capillary_range == 0.0


# ------------------------------------------------------------------------- programmes
PROGRAMME = """
[programme]
name = "tiny_periodic"
[specimen]
n = 80
seed = 1
boundary = "{boundary}"
[fidelity]
record_interval_steps = 500
[[test]]
id = "bonded"
figures = "6a"
stages = [{{ stage = "set_adhesion", P_s_N = 5 }}, {{ stage = "compress", p_kPa = [1, 20] }}]
"""


def test_programme_boundary_key_runs_periodic_specimens(tmp_path, monkeypatch):
    from dem_lab.paths import load_programme, run_programme

    monkeypatch.setenv("DEM_LAB_SPECIMENS", str(tmp_path / "specimens"))
    f = tmp_path / "p.toml"
    f.write_text(PROGRAMME.format(boundary="periodic"))
    prog = load_programme(f)
    assert prog.specimen["boundary"] == "periodic"
    manifest = run_programme(prog, tmp_path / "run", progress=False)
    assert manifest.data["specimen"]["protocol"] == "periodic-random-jacobi-v1"
    with xr.open_dataset(tmp_path / "run" / "bonded.nc", engine="netcdf4") as ds:
        assert ds.attrs["boundary"] == "periodic"
        assert float(ds.p.values[-1]) == pytest.approx(20, rel=0.05)
    assert [p.name for p in (tmp_path / "specimens").iterdir()] == [
        "paper_periodic-random-jacobi-v1_periodic_n80_e0.2620_seed1.nc"]
    # walls: the specimen dict of a walled programme is what it was (no boundary key)
    f.write_text(PROGRAMME.format(boundary="walls"))
    assert load_programme(f).specimen == {"n": 80, "seed": 1, "e0": PAPER_E0}


def test_programme_refuses_an_unknown_boundary_naming_the_key(tmp_path):
    from dem_lab.paths import load_programme
    from dem_lab.paths.programme import ProgrammeError

    f = tmp_path / "p.toml"
    f.write_text(PROGRAMME.format(boundary="round"))
    with pytest.raises(ProgrammeError, match=r"specimen.*boundary.*'?round'?.*walls, periodic"):
        load_programme(f)


def test_report_picture_leaves_out_the_contacts_across_the_cell_edges(run):
    """The report's specimen picture of a periodic result draws the contacts between wrapped centres that
    do not reach across the cell's edges: as many segments as the touching pairs whose minimum image is
    the plain difference, each no longer than the pair's reach."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from dem_lab.reports.figures import draw_specimen

    cell, _, _ = run
    ds = cell.results
    k = ds.sizes["snapshot"] - 1
    fig, ax = plt.subplots()
    draw_specimen(ax, ds, k, "periodic")
    (lines,) = [c for c in ax.collections if (c.get_gid() or "").startswith("forces:")]
    seg = np.array(lines.get_segments())
    x, y = ds.snap_x.values[k], ds.snap_y.values[k]
    ci, cj = ds.snap_contact_i.values[k], ds.snap_contact_j.values[k]
    fn = ds.snap_contact_fn.values[k]
    ok = (ci >= 0) & np.isfinite(fn) & (fn > 0)
    d = np.column_stack([x[cj[ok]] - x[ci[ok]], y[cj[ok]] - y[ci[ok]]])
    direct = [np.allclose(naive_minimum_image(v, cell.sim.cell_h), v) for v in d]
    assert 0 < len(seg) == sum(direct) < ok.sum()  # some contacts do reach across the edges
    reach = 2 * ds.radius.values.max()
    assert np.all(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1) <= reach)
    plt.close(fig)


@pytest.mark.validate
def test_walled_cell_records_equal_those_of_the_code_before_the_periodic_cell(tmp_path):
    """The walled cell's programme of ``test_cell_records`` (200 discs: bond, compress to equilibrium and
    for a time, hold, wet, shear) run by the code of the branch point in a subprocess and by this code:
    records, snapshots and attrs identical (``conftest.assert_same_results``: less what the files gained
    since and how long the specimen took to generate)."""
    from test_cell_records import PROGRAMME, SETUP

    old = git_archive(BRANCH_POINT, tmp_path / "before")
    files = {}
    for name, path in (("before", old), ("after", None)):
        out = tmp_path / f"{name}.nc"
        code = SETUP + PROGRAMME + f"cell.results.to_netcdf({str(out)!r}, engine='netcdf4')\n"
        if path is not None:
            code = f"import dem_lab\nassert dem_lab.__file__.startswith({str(path)!r}), dem_lab.__file__\n" + code
        env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / f"numba_cache_{name}"))
        if path is not None:
            env["PYTHONPATH"] = str(path)
        subprocess.run([sys.executable, "-c", code], cwd=path or tmp_path, env=env, check=True)
        with xr.open_dataset(out, engine="netcdf4") as ds:
            files[name] = ds.load()
    assert_same_results(files["before"], files["after"])


def test_vtk_and_env_pictures_leave_out_the_contacts_across_the_cell_edges(run):
    """The VTK export of a periodic result draws a line only for the contacts inside the cell (no line
    longer than a pair's reach) but counts every contact per disc; the env's picture does the same."""
    pytest.importorskip("meshio")
    from dem_lab.envs.render import draw_specimen as env_picture

    from dem_lab.export import snapshot_mesh

    cell, _, _ = run
    ds = cell.results
    k = ds.sizes["snapshot"] - 1
    mesh = snapshot_mesh(ds, k)
    ok = (ds.snap_contact_i.values[k] >= 0) & np.isfinite(ds.snap_contact_fn.values[k])
    lines = mesh.cells[1].data
    assert 0 < len(lines) < ok.sum()
    length = np.linalg.norm(mesh.points[lines[:, 1], :2] - mesh.points[lines[:, 0], :2], axis=1)
    assert np.all(length <= 2 * ds.radius.values.max())
    assert mesh.point_data["contacts"][: ds.sizes["particle"]].sum() == 2 * ok.sum()
    snap = cell.records.snapshots[-1]
    full, cut = env_picture(snap, cell.sim.radius), env_picture(snap, cell.sim.radius, boundary=PERIODIC)
    assert full.shape == cut.shape and not np.array_equal(full, cut)
