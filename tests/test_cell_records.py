"""A whole cell test's records do not depend on how the steps are computed.

One short test programme (bond, compress to equilibrium and for a time, hold a stress ratio,
wet in increments, shear) on a 200-disc specimen, run through the public stage API:

* by default through the cell's step kernel and once more with every ``Simulation.run`` replaced
  by the plain reference kernel ``naive.run_steps_reference``: the two results must be
  **identical** (``xr.testing.assert_identical``, records and attrs). The reference knows nothing
  of disc ranges, wall candidates or the escape box, so this checks the step kernel's bookkeeping
  over a real cell test, servo and records included.
* ``@pytest.mark.validate``: against the code of commit ``b778c8f`` (before the kernels and the
  cell were restructured), run in a subprocess from a ``git archive`` copy of that commit: the
  records and snapshots must be identical, bit for bit, attrs too (``conftest.assert_same_results``:
  less what the result files gained since, ``conftest.ADDED_SINCE``, and the time the specimen took to
  generate). Needs git and the repository's history.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys

import pytest
import xarray as xr
from conftest import assert_same_results, git_archive
from naive import run_steps_reference

from dem_lab import Fidelity, Specimen, TriaxialCell

BEFORE = "b778c8f"  # the last commit before the restructuring
PROGRAMME = """
cell.set_adhesion(5.0)
cell.compress(p=20)
cell.compress(p=40, duration=2e-4)
cell.hold(stress_ratio=1.3, path="constant_p", duration=2e-4)
cell.wet(increments=2, duration=2e-4)
cell.shear("constant_sigma3", axial_strain=0.003)
"""
SETUP = """
from dem_lab import Fidelity, Specimen, TriaxialCell
cell = TriaxialCell(Specimen.generate(n=200, seed=5), fidelity=Fidelity.quick(stress_tol=0.01), progress=False)
"""


def _run(specimen, on_reference: bool = False) -> xr.Dataset:
    cell = TriaxialCell(specimen, fidelity=Fidelity.quick(stress_tol=0.01), progress=False)
    if on_reference:  # the Python stage loop (the compiled servo loop's reference) on the reference kernel
        cell.sim.run = functools.partial(cell.sim.run_with, run_steps_reference)
        cell.compiled_loop = False
    exec(PROGRAMME, {"cell": cell})  # noqa: S102 - the fixed programme above
    return cell.results


def test_cell_records_equal_a_run_on_the_reference_kernel():
    specimen = Specimen.generate(n=200, seed=5)
    ours, reference = _run(specimen), _run(specimen, on_reference=True)
    assert ours.sizes["record"] > 20 and set(ours.stage.values.astype(str)) >= {"compress", "hold", "wet", "shear"}
    xr.testing.assert_identical(ours, reference)


@pytest.mark.validate
def test_cell_records_equal_those_of_the_code_before_the_restructuring(tmp_path):
    old = git_archive(BEFORE, tmp_path / "before")
    out = tmp_path / "before.nc"
    code = (f"import dem_lab\nassert dem_lab.__file__.startswith({str(old)!r}), dem_lab.__file__\n" + SETUP + PROGRAMME
            + f"cell.results.to_netcdf({str(out)!r}, engine='netcdf4')\n")
    env = dict(os.environ, PYTHONPATH=str(old), NUMBA_CACHE_DIR=str(tmp_path / "numba_cache"))
    subprocess.run([sys.executable, "-c", code], cwd=old, env=env, check=True)
    with xr.open_dataset(out, engine="netcdf4") as ds:
        before = ds.load()
    ours = _run(Specimen.generate(n=200, seed=5))
    ours.to_netcdf(tmp_path / "after.nc", engine="netcdf4")
    with xr.open_dataset(tmp_path / "after.nc", engine="netcdf4") as ds:
        after = ds.load()
    assert after.attrs["threading_layer"] == "serial"
    assert_same_results(before, after)
