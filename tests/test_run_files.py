"""Result files of a real (tiny) programme run with replicates: CF attributes, coordinates, compression,
one dataset per run (``open_run``), the checkpoint rule and the VTK export (docs/results.md)."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import netCDF4
import numpy as np
import pytest
import xarray as xr
from dem_lab.paths import load_programme, open_run, run_programme

from dem_lab import __version__
from dem_lab.cli import main as cli

PROGRAMME = """
[programme]
name = "files"
replicates = 2
stage_duration_s = 0.0005
[specimen]
n = 80
seed = 2
[fidelity]
record_interval_steps = 300
[[test]]
id = "iso"
figures = "6a"
stages = [{ stage = "set_adhesion", P_s_N = 5 }, { stage = "compress", p_kPa = [1, 10] }]
[[test]]
id = "wet"
figures = "6b,7"
stages = [
    { stage = "set_suction", suction_kPa = 147 },
    { stage = "compress", p_kPa = 10 },
    { stage = "wet", increments = 2 },
]
[[test]]
id = "too_long"
figures = "6a"
stages = [
    { stage = "set_adhesion", P_s_N = 5 },
    { stage = "compress", p_kPa = 1 },
    # the largest duration the checker accepts (60 s, docs/limits.md) needs more than max_stage_steps
    # steps, so the cell refuses it when the stage begins: the test fails at run time
    { stage = "compress", p_kPa = 2, stage_duration_s = 60 },
]
"""
DONE = ("iso_r0", "iso_r1", "wet_r0", "wet_r1")
FAILED = ("too_long_r0", "too_long_r1")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("files")
    f = d / "files.toml"
    f.write_text(PROGRAMME)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DEM_LAB_SPECIMENS", str(d / "specimens"))
        manifest = run_programme(load_programme(f), d / "run", workers=1, progress=False)
    return d / "run", manifest


def test_run_outcome(run):
    _, manifest = run
    status = {k: v["status"] for k, v in manifest.tests.items()}
    assert status == {**dict.fromkeys(DONE, "done"), **dict.fromkeys(FAILED, "failed")}, status
    assert "max_stage_steps" in manifest.tests["too_long_r0"]["error"]


# -- the checkpoint rule (docs/programmes.md) ----------------------------------------------------

def test_checkpoints_kept_only_for_tests_not_done(run):
    out, _ = run
    assert sorted(p.stem for p in (out / "checkpoints").glob("*.nc")) == sorted(FAILED)
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == sorted(f"{t}.nc" for t in FAILED)


# -- CF attributes, coordinates, units, compression ------------------------------------------------

def test_cf_global_attributes_and_record_coordinates(run):
    out, _ = run
    with xr.open_dataset(out / "iso_r1.nc") as ds:
        a = ds.attrs
        assert a["Conventions"] == "CF-1.10"
        assert a["title"] == "dem-lab programme files, test iso_r1"
        assert a["source"].startswith(f"dem-lab {__version__}")
        assert "Simulating the collapse of unsaturated soil by DEM (2002)" in a["references"]
        first, cell = a["history"].split("\n")
        assert first.endswith("dem-lab run files.toml --scale quick: test iso_r1") and first[:4].isdigit()
        # each stage with what ended it, as its closing record says (held: at its target or off it)
        ends = ds["end_reason"].values[ds["end_of_stage"].values == 1].astype(str).tolist()
        assert ends[0] == "set" and set(ends[1:]) <= {"duration", "duration_off_target"}
        assert cell == f"TriaxialCell stages: 0 set_adhesion (set); 1 compress ({ends[1]}); 2 compress ({ends[2]})"
        assert {"time", "eps1"} <= set(ds["e"].coords) and ds["time"].dims == ("record",)
        assert ds["time"].attrs["units"] == "s" and ds["eps1"].attrs["units"] == "1"
        for v in ds.variables.values():
            assert ("units" in v.attrs) == (v.dtype.kind not in "OUS"), v.name   # strings carry no units
        assert ds["step"].dtype == np.int64 and ds["end_of_stage"].dtype == np.int64
    with netCDF4.Dataset(out / "iso_r1.nc") as nc:
        for name, v in nc.variables.items():
            if v.dtype != str:
                assert v.filters()["zlib"] and v.filters()["complevel"] == 4, name


def test_checkpoint_holds_the_cf_attributes_too(run):
    out, _ = run
    with xr.open_dataset(out / "checkpoints" / "too_long_r0.nc") as ds:
        assert ds.attrs["Conventions"] == "CF-1.10" and "state_json" in ds.attrs
        assert "time" in ds.coords


# -- one dataset per run ---------------------------------------------------------------------------

def test_open_run_one_dataset_test_by_replicate(run):
    out, _ = run
    ds = open_run(out)
    assert list(ds["test"].values) == ["iso", "wet"]      # the failed tests wrote no result file
    assert list(ds["replicate"].values) == [0, 1]
    assert ds["e"].dims == ("test", "replicate", "stage_index", "sample")
    for name in ("step", "end_of_stage", "seed"):
        assert ds[name].dtype == np.int64, name            # ints stay ints (padded with -1)
    assert ds["seed"].sel(test="iso").values.tolist() == [2, 3]     # consecutive specimen seeds
    assert ds["test_id"].sel(test="wet", replicate=1).item() == "wet_r1"
    assert "replicate" not in ds.attrs and ds.attrs["Conventions"] == "CF-1.10"
    for tid, base, r in (("iso_r0", "iso", 0), ("wet_r1", "wet", 1)):
        with xr.open_dataset(out / f"{tid}.nc") as one:
            si, eos, e = one["stage_index"].values, one["end_of_stage"].values, one["e"].values
            for s in np.unique(si):
                # the settled state of each stage at sample -1, whatever its position in the file
                closing = e[(si == s) & (eos == 1)]
                assert ds["e"].sel(test=base, replicate=r, stage_index=s, sample=-1).item() == closing[0]
                running = e[(si == s) & (eos == 0)]
                got = ds["e"].sel(test=base, replicate=r, stage_index=s).values[1:1 + running.size]
                np.testing.assert_array_equal(got, running)
                assert not ds["present"].sel(test=base, replicate=r, stage_index=s).values[1 + running.size:].any()
            t0 = one["time"].values[si == 0][-1]
            np.testing.assert_allclose(ds["stage_time"].sel(test=base, replicate=r, stage_index=1, sample=-1),
                                       one["time"].values[(si == 1) & (eos == 1)][0] - t0)
    # replicates are aligned by stage, not by record position: their record counts differ
    with xr.open_dataset(out / "iso_r0.nc") as a, xr.open_dataset(out / "iso_r1.nc") as b:
        assert a.sizes["record"] != b.sizes["record"]
    mean = ds["e"].sel(test="iso", sample=-1).mean("replicate")
    assert np.isfinite(mean.sel(stage_index=[1, 2])).all()
    # where a test has no record: ints padded with -1, floats with NaN, strings with ""
    absent = ~ds["present"].values
    assert absent.any() and (ds["step"].values[absent] == -1).all() and np.isnan(ds["e"].values[absent]).all()
    assert (ds["stage"].values[absent] == "").all()


# -- VTK for ParaView ------------------------------------------------------------------------------

def test_export_vtk_read_back_with_meshio(run, tmp_path):
    meshio = pytest.importorskip("meshio")
    out, _ = run
    assert cli(["export", str(out), "--vtk", "--out", str(tmp_path / "vtk")]) == 0
    pvds = sorted((tmp_path / "vtk").glob("*.pvd"))
    assert [p.stem for p in pvds] == sorted(DONE)    # failed tests wrote no result file
    with xr.open_dataset(out / "wet_r0.nc") as ds:
        ds = ds.load()
    root = ET.parse(tmp_path / "vtk" / "wet_r0.pvd").getroot()
    entries = root.find("Collection").findall("DataSet")
    rec = ds["snapshot_record"].values
    keep = [k for k in range(rec.size) if k == 0 or rec[k] != rec[k - 1]]
    assert [e.get("file") for e in entries] == [f"wet_r0/wet_r0_{k:04d}.vtu" for k in keep]
    times = [float(e.get("timestep")) for e in entries]
    assert times == [float(ds["time"].values[rec[k]]) for k in keep] and np.all(np.diff(times) > 0)
    n = ds.sizes["particle"]
    for k in (0, rec.size - 1):
        m = meshio.read(tmp_path / "vtk" / "wet_r0" / f"wet_r0_{k:04d}.vtu")
        np.testing.assert_array_equal(m.points[:n, 0], ds["snap_x"].values[k])
        np.testing.assert_array_equal(m.points[:n, 1], ds["snap_y"].values[k])
        np.testing.assert_array_equal(m.point_data["radius"][:n], ds["radius"].values)
        np.testing.assert_array_equal(m.point_data["velocity"][:n, 0], ds["snap_vx"].values[k])
        np.testing.assert_array_equal(m.point_data["omega"][:n], ds["snap_omega"].values[k])
        lines = np.concatenate([c.data for c in m.cells if c.type == "line"])
        kind = np.concatenate([d for c, d in zip(m.cells, m.cell_data["cell_kind"], strict=True) if c.type == "line"])
        fn = np.concatenate([d for c, d in zip(m.cells, m.cell_data["f_n"], strict=True) if c.type == "line"])
        ci, cj, f = (ds[v].values[k] for v in ("snap_contact_i", "snap_contact_j", "snap_contact_fn"))
        valid = ci >= 0
        np.testing.assert_array_equal(lines[kind == 1], np.c_[ci[valid], cj[valid]])
        np.testing.assert_array_equal(fn[kind == 1], f[valid])
        # the walls' box: 4 lines through the corners at snap_wall_pos
        left, right, bottom, top = ds["snap_wall_pos"].values[k]
        corners = m.points[lines[kind == 2].ravel()][:, :2]
        assert {tuple(c) for c in corners} == {(left, bottom), (right, bottom), (right, top), (left, top)}
        # per-disc contact count and force sum from the contact list
        np.testing.assert_array_equal(m.point_data["contacts"][:n], np.bincount(np.r_[ci[valid], cj[valid]],
                                                                                 minlength=n))
        assert m.point_data["f_n_sum"][:n].sum() == pytest.approx(2 * f[valid].sum())


def test_export_needs_a_format(run, capsys):
    out, _ = run
    assert cli(["export", str(out)]) == 2
    assert "--vtk" in capsys.readouterr().err


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        cli(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.startswith(f"dem-lab {__version__}")


def test_export_api_on_an_old_file_without_velocities(run, tmp_path):
    meshio = pytest.importorskip("meshio")
    from dem_lab.export import export_vtk
    out, _ = run
    with xr.open_dataset(out / "iso_r0.nc") as ds:
        old = ds.load().drop_vars(["snap_vx", "snap_vy", "snap_omega"])
    old.to_netcdf(tmp_path / "old.nc")
    (pvd,) = export_vtk(tmp_path / "old.nc")
    assert pvd == tmp_path / "old_vtk" / "iso_r0.pvd"
    m = meshio.read(tmp_path / "old_vtk" / "iso_r0" / "iso_r0_0000.vtu")
    assert "velocity" not in m.point_data and "radius" in m.point_data



def test_figures_of_a_real_run_with_replicates_draw_the_mean(run):
    from dem_lab.reports import load_programme as load_results
    from dem_lab.reports.figures import build_figures
    from matplotlib.collections import PolyCollection

    out, _ = run
    tests = load_results(out).tests
    ax = build_figures(tests, [])["fig6a"].axes[0]
    (line,) = [ln for ln in ax.get_lines() if ln.get_gid() == "states:iso"]
    assert line.get_label() == "P_s = 5 N, mean of 2 replicates"
    assert [c for c in ax.collections if isinstance(c, PolyCollection) and c.get_gid() == "band:iso"]
    ds = open_run(out)
    settled = ds["e"].sel(test="iso", sample=-1, stage_index=[1, 2])
    np.testing.assert_allclose(line.get_ydata(), settled.mean("replicate").values)
