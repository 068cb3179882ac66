"""Fixture factories for small DEM states (HOOMD ``conftest.py`` style).

Each factory returns plain arrays or a ready :class:`~dem_lab.core.Simulation`; all are small
enough that a test runs in well under a second once the kernels are compiled (they compile once
per session and Numba caches them on disk).

* ``make_two_discs`` - two discs on the x axis, far from the walls, approaching or touching;
* ``make_random_assembly`` - random (overlapping) polydisperse centres in a box, for the
  neighbour search;
* ``make_lattice`` - a hexagonal (triangular) lattice of equal discs with a chosen overlap;
* ``small_specimen`` - one generated 120-disc paper-grading specimen per session.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from dem_lab.core import Material, Simulation

R_SMALL = 2.5e-3  # m, the paper's small disc (seed section 3.2)
R_LARGE = 4.5e-3  # m, the paper's large disc


ROOT = Path(__file__).resolve().parents[1]

#: the machine record of every bench result (docs/benchmarks.md, "Methods"; dem_lab.bench.machine)
MACHINE_KEYS = {"cpu", "cpus", "python", "numba", "numpy", "threading_layer", "numba_threads", "load_average",
                "date"}


def git_archive(commit: str, dest: Path, *paths: str) -> Path:
    """Extract ``paths`` (default everything) of ``commit`` of this repository into ``dest``; skip the
    test when git or the commit is missing (a copy without history). Returns ``dest``."""
    if shutil.which("git") is None or subprocess.run(["git", "-C", str(ROOT), "cat-file", "-e", commit],
                                                     capture_output=True).returncode != 0:
        pytest.skip(f"needs git and commit {commit}")
    dest.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit, *paths], capture_output=True,
                             check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


#: What the result files gained after the older commits the ``validate`` comparisons run (docs/results.md):
#: snapshot velocities, the bridge count (0 under the seed's rule, checked), the CF and provenance attributes,
#: the threading layer, the capillary-range option (0: the seed's rule, checked); ``time`` and ``eps1``
#: became coordinates, the text variables lost their ``units = 1``, and a hold that ends off its target
#: ends with ``duration_off_target`` where it said ``duration``.
ADDED_SINCE = {"vars": ("snap_vx", "snap_vy", "snap_omega"),
               "attrs": ("Conventions", "source", "dem_lab_git_commit", "history", "references", "threading_layer",
                         "threading_layer_note", "specimen_generation_seconds")}


def _same_value(a, b) -> bool:
    """``a == b``, with NaN equal to NaN (an attribute such as ``stage_duration`` is NaN for 'to equilibrium')."""
    try:
        return bool(np.array_equal(a, b, equal_nan=True))
    except TypeError:        # text, dicts: no NaN to care about
        return a == b


def assert_same_results(before, after) -> None:
    """The result Datasets of an older commit (``before``) and of this code (``after``) hold the same
    records and snapshots: every variable the older file has, bit for bit, with the same dimensions, and
    the same attributes (less :data:`ADDED_SINCE` and how long the specimen took to generate). The
    variable attributes of text variables are left out (their wording changed); those of numbers are
    compared."""
    import json

    import xarray as xr

    after = after.reset_coords().drop_vars([v for v in ADDED_SINCE["vars"] if v in after and v not in before])
    before = before.reset_coords()
    if "duration_off_target" not in before["end_reason"].attrs["long_name"]:
        # the older code named a hold that ended off its target "duration" too
        after["end_reason"] = after["end_reason"].where(after["end_reason"] != "duration_off_target", "duration")
    if "bridges" in after and "bridges" not in before:
        assert float(abs(after["bridges"]).max()) == 0.0   # the seed's rule: no bridge beyond contact
        after = after.drop_vars("bridges")
    if "material_capillary_range" in after.attrs and "material_capillary_range" not in before.attrs:
        assert after.attrs["material_capillary_range"] == 0.0
    attrs = []
    for ds in (before, after):
        a = {k: v for k, v in ds.attrs.items() if k not in ADDED_SINCE["attrs"] and k != "material_capillary_range"}
        info = json.loads(a.pop("specimen_json"))
        info.pop("generation_seconds")
        attrs.append({**a, "specimen_json": info})
    assert sorted(attrs[0]) == sorted(attrs[1])
    for key, value in attrs[0].items():
        assert _same_value(value, attrs[1][key]), key
    assert sorted(before.data_vars) == sorted(after.data_vars)
    for name in before.data_vars:
        b, a = before[name], after[name]
        assert b.dims == a.dims, name
        assert np.array_equal(b.values, a.values, equal_nan=b.dtype.kind == "f"), name
        if b.dtype.kind not in "US":
            assert b.attrs == a.attrs, name
    xr.testing.assert_equal(before, after)


def undamped(material: Material | None = None, **over) -> Material:
    """Table I (or ``material``) with every dashpot switched off."""
    m = material or Material()
    kw = dataclasses.asdict(m)
    kw.update(etan_pp=0.0, etas_pp=0.0, etan_pw=0.0, etas_pw=0.0)
    kw.update(over)
    return Material(**kw)


def with_params(material: Material | None = None, **over) -> Material:
    """Table I (or ``material``) with some fields replaced."""
    m = material or Material()
    kw = dataclasses.asdict(m)
    kw.update(over)
    return Material(**kw)


@pytest.fixture
def make_two_discs():
    """Factory: two discs centred on y = 0, i at x < 0 and j at x > 0, walls 10 cm away.

    ``gap`` (m) is the surface gap (negative = overlap); ``v_rel`` (m/s) is the approach speed,
    split so that the total momentum is zero.
    """

    def make(r_i=R_SMALL, r_j=R_SMALL, gap=1e-7, v_rel=0.0, material=None, dt=2e-8, p_s=0.0, **kw):
        material = material or Material()
        d = r_i + r_j + gap
        pos = np.array([[-d / 2, 0.0], [d / 2, 0.0]])
        radius = np.array([r_i, r_j])
        m = radius**2  # mass ratio only (same density and thickness)
        vel = np.array([[v_rel * m[1] / m.sum(), 0.0], [-v_rel * m[0] / m.sum(), 0.0]])
        walls = [-0.1, 0.1, -0.1, 0.1]
        return Simulation(pos, radius, walls, material=material, dt=dt, p_s=p_s, vel=vel, **kw)

    return make


@pytest.fixture
def make_random_assembly():
    """Factory: ``(pos, radius, box)`` of ``n`` random, possibly overlapping discs.

    Radii uniform in ``[r_min, r_max]`` (polydisperse) and centres uniform in a square box of
    side chosen for a solid fraction ``phi`` (overlaps allowed), from ``numpy.random.default_rng(seed)``.
    """

    def make(n=300, seed=0, r_min=1.0e-3, r_max=4.5e-3, phi=0.8):
        rng = np.random.default_rng(seed)
        radius = rng.uniform(r_min, r_max, n)
        side = math.sqrt(np.sum(math.pi * radius**2) / phi)
        pos = rng.uniform(0.0, side, (n, 2))
        return pos, radius, np.array([0.0, side, 0.0, side])

    return make


@pytest.fixture
def make_lattice():
    """Factory: ``(pos, radius)`` of a triangular lattice ``nx`` by ``ny`` of equal discs.

    Nearest neighbours sit at ``2 r - overlap`` (m), so every lattice bond starts with that overlap.
    """

    def make(nx=6, ny=6, r=R_SMALL, overlap=0.0, origin=(0.0, 0.0)):
        a = 2.0 * r - overlap
        pts = []
        for row in range(ny):
            for col in range(nx):
                pts.append((origin[0] + a * (col + 0.5 * (row % 2)), origin[1] + a * math.sqrt(3.0) / 2.0 * row))
        pos = np.array(pts)
        return pos, np.full(len(pts), r)

    return make


@pytest.fixture(scope="session")
def small_specimen():
    """One generated paper-grading specimen (120 discs, seed 7), shared by the session."""
    from dem_lab.specimen import Specimen

    return Specimen.generate(n=120, seed=7)


#: A tiny programme of the study's kind (1 ms stage control, 80-disc walled specimens, 2 replicates): an
#: isotropic compression and a wetting at 100 kPa with P_s = 20 N (figures 6b, 7, 11: snapshots before and
#: after the wetting), for the commands and scripts that read result files (tests/test_scripts.py,
#: tests/test_doc_blocks.py).
TINY_STUDY = """
[programme]
name = "tiny_study"
stage_duration_s = 0.001
replicates = 2
[specimen]
n = 80
seed = 0
[[test]]
id = "iso_Ps5"
figures = "6a"
stages = [{ stage = "set_adhesion", P_s_N = 5 }, { stage = "compress", p_kPa = [1, 2, 5] }]
[[test]]
id = "wet_Ps20_p100"
figures = "6b,7,11"
stages = [
    { stage = "set_adhesion", P_s_N = 20 },
    { stage = "compress", p_kPa = 100, via_kPa = [10] },
    { stage = "wet", increments = 2 },
]
"""


@pytest.fixture(scope="session")
def tiny_study_run(tmp_path_factory):
    """The output directory of ``dem-lab run`` on :data:`TINY_STUDY` (its own specimen library)."""
    from dem_lab.cli import main as cli

    d = tmp_path_factory.mktemp("tiny_study")
    (d / "tiny_study.toml").write_text(TINY_STUDY)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DEM_LAB_SPECIMENS", str(d / "specimens"))
        assert cli(["run", str(d / "tiny_study.toml"), "--out", str(d / "run"), "--workers", "1",
                    "--no-progress"]) == 0
    return d / "run"
