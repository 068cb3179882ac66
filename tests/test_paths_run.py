"""Running programmes (docs/programmes.md): result files and manifest as docs/results.md says; an
interrupted programme (KeyboardInterrupt inside a stage, or SIGTERM to ``dem-lab run``) resumes to
files identical to an uninterrupted run; serial, process-pool and Dask runs give identical files.

Tiny specimens (80 discs) and short stages keep the whole module to well under a minute of DEM.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import xarray as xr
from dem_lab.paths import load_programme, open_sweep, resume_programme, run_programme
from dem_lab.paths.runner import WorkersLost

from dem_lab.cli import main as cli
from dem_lab.core import Simulation

PROGRAMME = """
[programme]
name = "tiny"
[specimen]
n = 80
seed = 1
[fidelity]
record_interval_steps = 500
[[test]]
id = "iso_Ps{P_s}"
figures = "6a"
stages = [{ stage = "set_adhesion", P_s_N = "{P_s}" }, { stage = "compress", p_kPa = [1, 10, 50] }]
[test.sweep]
P_s = [0, 5]
[[test]]
id = "suction_wet"
figures = "6b,7"
stages = [
    { stage = "set_suction", suction_kPa = 147 },
    { stage = "compress", p_kPa = 20, via_kPa = [1, 5] },
    { stage = "wet", increments = 3 },
]
[[test]]
id = "wetshear"
figures = "9"
stages = [
    { stage = "set_adhesion", P_s_N = 5 },
    { stage = "compress", p_kPa = [1, 50] },
    { stage = "hold", stress_ratio = 1.5, path = "constant_p" },
    { stage = "wet", increments = 2 },
    { stage = "shear", path = "constant_p", axial_strain = 0.01 },
]
"""
TESTS = ("iso_Ps0", "iso_Ps5", "suction_wet", "wetshear")


@pytest.fixture(scope="module")
def programme(tmp_path_factory):
    """The programme file, with a private specimen library (inherited by worker processes)."""
    d = tmp_path_factory.mktemp("programme")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DEM_LAB_SPECIMENS", str(d / "specimens"))
        f = d / "tiny.toml"
        f.write_text(PROGRAMME)
        yield f


@pytest.fixture(scope="module")
def reference(programme, tmp_path_factory):
    """Uninterrupted serial run through the CLI, with the report; counts the DEM step calls."""
    out = tmp_path_factory.mktemp("reference") / "run"
    calls = {"n": 0}
    run = Simulation.run

    def counting(self, n):
        calls["n"] += 1
        return run(self, n)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Simulation, "run", counting)
        assert cli(["run", str(programme), "--out", str(out), "--workers", "1", "--report", "--no-progress"]) == 0
    return out, calls["n"]


def assert_same_results(a_dir, b_dir):
    for t in TESTS:
        with xr.open_dataset(a_dir / f"{t}.nc") as a, xr.open_dataset(b_dir / f"{t}.nc") as b:
            assert set(a.data_vars) == set(b.data_vars)
            for v in a.variables:   # coordinates (time, eps1) too
                xr.testing.assert_identical(a[v], b[v])


def wait_for_checkpoint(out, proc=None, timeout=120.0):
    """Until the first test has closed a stage (a checkpoint exists): the programme is mid-way."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and (proc is None or proc.poll() is None):
        if (out / "checkpoints").is_dir() and any((out / "checkpoints").glob("*.nc")):
            return
        time.sleep(0.05)


def test_result_files_manifest_and_report(reference, programme):
    out, _ = reference
    m = json.loads((out / "manifest.json").read_text())
    assert {k: v["status"] for k, v in m["tests"].items()} == dict.fromkeys(TESTS, "done")
    assert m["programme"]["text"] == PROGRAMME and m["scale"] == "quick"
    assert set(m["versions"]) >= {"dem_lab", "numpy", "numba"} and m["seeds"] == dict.fromkeys(TESTS, 1)
    assert (out / "report" / "index.html").exists()
    assert not list(out.glob("*.tmp")) and not (out / "checkpoints").exists()
    with xr.open_dataset(out / "suction_wet.nc") as ds:
        a = ds.attrs
        assert (a["test_id"], a["programme"], a["scale"], a["figures"], a["path"]) == \
            ("suction_wet", "tiny", "quick", "6b,7", "isotropic")
        assert a["wet_p"] == 20.0 and "wet_stress_ratio" not in a
        # suction mode: P_s measured, Eq. 4 with sigma_0(147 kPa) = 65 kPa gives about 5 N
        assert 4.5 < a["initial_P_s"] < 5.5 and ds["suction"].values[0] == 147.0
        assert ds["suction"].values[-1] == 0.0 and ds["P_s"].values[-1] == 0.0
        assert list(ds["stage_index"].values[ds["end_of_stage"].values == 1]) == list(range(5))
    with xr.open_dataset(out / "wetshear.nc") as ds:
        assert ds.attrs["path"] == "constant_p" and ds.attrs["wet_stress_ratio"] == 1.5
        assert ds.attrs["initial_P_s"] == 5.0 and json.loads(ds.attrs["sweep_json"]) == {}
    with xr.open_dataset(out / "iso_Ps5.nc") as ds:
        assert json.loads(ds.attrs["sweep_json"]) == {"P_s": 5}
        assert list(ds["p"].values[ds["end_of_stage"].values == 1][1:]) == pytest.approx([1, 10, 50], rel=0.02)


def test_open_sweep_combines_along_test(reference):
    out, _ = reference
    ds = open_sweep(out)        # the older name of open_run (tests/test_run_files.py)
    assert list(ds["test"].values) == sorted(TESTS) and ds.sizes["replicate"] == 1
    assert ds["initial_P_s"].sel(test="iso_Ps5").item() == 5.0 and ds["sweep_P_s"].sel(test="iso_Ps0").item() == 0
    with xr.open_dataset(out / "wetshear.nc") as one:
        got = ds["e"].sel(test="wetshear", replicate=0)
        present = ds["present"].sel(test="wetshear", replicate=0)
        assert int(present.sum()) == one.sizes["record"]
        closing = one["e"].values[one["end_of_stage"].values == 1]
        np.testing.assert_array_equal(got.sel(sample=-1).values[:closing.size], closing)


def test_keyboard_interrupt_inside_a_stage_then_resume_is_identical(reference, programme, tmp_path, monkeypatch):
    ref, total = reference
    out = tmp_path / "run"
    calls = {"n": 0}
    run = Simulation.run

    def interrupting(self, n):
        calls["n"] += 1
        if calls["n"] == int(0.7 * total):
            raise KeyboardInterrupt
        return run(self, n)
    monkeypatch.setattr(Simulation, "run", interrupting)
    with pytest.raises(KeyboardInterrupt):
        run_programme(load_programme(programme), out, progress=False)
    status = {k: v["status"] for k, v in json.loads((out / "manifest.json").read_text())["tests"].items()}
    assert "running" not in status.values() and "done" in status.values() and "pending" in status.values()
    for t, s in status.items():
        assert (out / f"{t}.nc").exists() == (s == "done")
    assert list((out / "checkpoints").glob("*.nc")), "the interrupted test keeps its last closed stage"
    monkeypatch.setattr(Simulation, "run", run)
    assert cli(["resume", str(out), "--workers", "1", "--no-progress"]) == 0
    assert_same_results(ref, out)


def test_sigterm_to_dem_lab_run_then_resume_is_identical(reference, programme, tmp_path):
    ref, _ = reference
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "dem_lab", "run", str(programme), "--out", str(out),
                             "--workers", "2", "--no-progress"], stderr=subprocess.PIPE, env=dict(os.environ))
    wait_for_checkpoint(out, proc)
    proc.send_signal(signal.SIGTERM)
    rc = proc.wait(60)
    err = proc.stderr.read().decode()
    assert rc == 130, err
    assert "dem-lab resume" in err
    status = {k: v["status"] for k, v in json.loads((out / "manifest.json").read_text())["tests"].items()}
    assert "running" not in status.values() and "pending" in status.values()
    manifest = resume_programme(out, progress=False)
    assert {v["status"] for v in manifest.tests.values()} == {"done"}
    assert_same_results(ref, out)


def test_process_pool_gives_identical_results(reference, programme, tmp_path):
    ref, _ = reference
    run_programme(load_programme(programme), tmp_path / "run", workers=2, progress=False)
    assert_same_results(ref, tmp_path / "run")


def test_killed_worker_leaves_a_resumable_run(reference, programme, tmp_path):
    """SIGKILL of a pool worker mid-programme: the run stops (WorkersLost), nothing is 'running' or
    'failed', and resuming gives the uninterrupted files."""
    ref, _ = reference
    out = tmp_path / "run"

    def kill_a_worker():
        wait_for_checkpoint(out)
        workers = [p for p in multiprocessing.active_children() if p.name.startswith("SpawnProcess")]
        os.kill(workers[0].pid, signal.SIGKILL)
    killer = threading.Thread(target=kill_a_worker)
    killer.start()
    with pytest.raises(WorkersLost, match="dem-lab resume"):
        run_programme(load_programme(programme), out, workers=2, progress=False)
    killer.join()
    status = {k: v["status"] for k, v in json.loads((out / "manifest.json").read_text())["tests"].items()}
    assert set(status.values()) <= {"pending", "done"} and "pending" in status.values()
    resume_programme(out, progress=False)
    assert_same_results(ref, out)


def test_dask_local_cluster_gives_identical_results(reference, programme, tmp_path):
    distributed = pytest.importorskip("distributed")
    ref, _ = reference
    with distributed.LocalCluster(processes=False, n_workers=1, threads_per_worker=1, dashboard_address=None) as lc, \
            distributed.Client(lc) as client:
        run_programme(load_programme(programme), tmp_path / "run", dask=client, progress=False)
    assert_same_results(ref, tmp_path / "run")


def test_failed_test_is_recorded_and_cli_errors(programme, tmp_path, capsys):
    f = tmp_path / "fail.toml"
    f.write_text(PROGRAMME.replace("record_interval_steps = 500", "max_stage_steps = 40"))
    out = tmp_path / "run"
    assert cli(["run", str(f), "--out", str(out), "--workers", "1", "--no-progress"]) == 1
    tests = json.loads((out / "manifest.json").read_text())["tests"]
    assert tests["iso_Ps5"]["status"] == "failed"
    assert "StageError" in tests["iso_Ps5"]["error"] and "compress p = 1 kPa" in tests["iso_Ps5"]["error"]
    assert not (out / "iso_Ps5.nc").exists()
    assert cli(["run", str(f), "--out", str(out)]) == 2            # the directory holds a run already
    assert "dem-lab resume" in capsys.readouterr().err
    (tmp_path / "bad.toml").write_text(PROGRAMME.replace("p_kPa = 20", "p_kPa = -20"))
    assert cli(["run", str(tmp_path / "bad.toml"), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "bad.toml: test[1].stages[1].p_kPa = -20: must be a number in (0, 100000] kPa" in err
    assert not (tmp_path / "b").exists()


def test_replicates_write_one_file_each_with_their_seed_and_control(programme, tmp_path):
    text = """
[programme]
name = "reps"
replicates = 2
stage_duration_s = 0.0005
[specimen]
n = 80
seed = 4
[[test]]
id = "iso"
figures = "6a"
stages = [{ stage = "set_adhesion", P_s_N = 5 }, { stage = "compress", p_kPa = [1, 10] }]
"""
    f = tmp_path / "reps.toml"
    f.write_text(text)
    out = tmp_path / "run"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DEM_LAB_SPECIMENS", str(programme.parent / "specimens"))
        run_programme(load_programme(f), out, workers=1, progress=False)
    seeds = []
    for r in (0, 1):
        with xr.open_dataset(out / f"iso_r{r}.nc") as ds:
            assert (ds.attrs["replicate"], ds.attrs["replicates"], ds.attrs["replicate_of"]) == (r, 2, "iso")
            assert ds.attrs["stage_control"] == "duration 0.0005 s" and ds.attrs["stage_duration"] == 0.0005
            ends = ds["end_reason"].values[ds["end_of_stage"].values == 1].astype(str)
            # held for the duration, at the target at the end or not (duration_off_target)
            assert [e.removesuffix("_off_target") for e in ends] == ["set", "duration", "duration"]
            seeds.append(ds.attrs["seed"])
    assert seeds == [4, 5]


def test_a_result_file_restarts_the_test_bit_identically(programme, tmp_path):
    """Every result file holds the full state: restored from it, a test continues exactly as the same
    test continued in memory."""
    from dem_lab.paths.runner import _open_cell

    from dem_lab.cell import TriaxialCell

    prog = load_programme(programme)
    test = prog.test("iso_Ps5")
    out = tmp_path / "run"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DEM_LAB_SPECIMENS", str(programme.parent / "specimens"))
        run_programme(prog, out, workers=1, progress=False)
        task = prog.task(test, tmp_path / "again")
        cell, _ = _open_cell(task, tmp_path / "again" / "none.nc")
    for kind, kwargs, _ in task["stages"]:
        getattr(cell, kind)(**kwargs)
    restored = TriaxialCell.restore(out / "iso_Ps5.nc", progress=False)
    for c in (cell, restored):
        c.compress(p=70)
    a, b = cell.results, restored.results
    for v in ("e", "p", "step", "coordination", "contact_normals"):
        assert (a[v].values == b[v].values).all(), v
    assert (cell.sim.pos == restored.sim.pos).all()


def test_warm_up_tries_every_stage_and_runs_the_plain_kernel_even_when_stages_fail(monkeypatch):
    """The worker processes must find every kernel compiled (two compiling one kernel at once can corrupt
    Numba's cache, docs/programmes.md): a stage that cannot finish on the warm-up's small cell must not keep
    the stages after it from compiling theirs, and the plain step kernel runs last; a stop request still
    stops it."""
    from dem_lab.paths import execution
    from dem_lab.paths.hygiene import Interrupted

    ran, steps = [], []

    def failing_stage(cell, kind, kwargs, check=None):
        ran.append((kind, kwargs))
        raise RuntimeError("did not reach its target within 20000 steps")

    run = Simulation.run
    monkeypatch.setattr(execution, "run_stage", failing_stage)
    monkeypatch.setattr(Simulation, "run", lambda self, n: steps.append(n) or run(self, n))
    execution.warm_up(boundary="periodic")
    assert ran == list(execution.WARM_UP_STAGES) and steps == [1]
    assert {"set_suction", "compress", "hold", "wet", "shear"} <= {kind for kind, _ in ran}
    assert any("inertial_number" in kw for kind, kw in ran if kind == "compress")  # the constant-rate loop

    def stopped(cell, kind, kwargs, check=None):
        raise Interrupted("SIGTERM")
    monkeypatch.setattr(execution, "run_stage", stopped)
    with pytest.raises(Interrupted):
        execution.warm_up(boundary="periodic")
