"""Every input typed and bounded where it enters, by one set of rules (``dem_lab.bounds``, docs/limits.md).

The lab API, ``Fidelity``, the specimen generator and the programme checker refuse the same values
with the same ranges; booleans are not numbers; the docs list exactly the module's bounds.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from dem_lab.paths import parse_programme
from dem_lab.paths.schema import ProgrammeError
from hypothesis import given, settings
from hypothesis import strategies as st

from dem_lab import bounds
from dem_lab.cell import Fidelity, TriaxialCell
from dem_lab.specimen import Specimen

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def specimen():
    return Specimen.generate(n=80, seed=0)


@pytest.fixture
def cell(specimen):
    return TriaxialCell(specimen, fidelity=Fidelity.quick(max_stage_steps=20_000), progress=False)


def programme(stages: str = "", specimen: str = "", fidelity: str = "") -> str:
    return (f"[specimen]\nn = 80\n{specimen}\n[fidelity]\n{fidelity}\n[[test]]\nid = \"t\"\nfigures = \"6a\"\n"
            f"stages = [{{ stage = \"set_adhesion\", P_s_N = 5 }}, {{ stage = \"compress\", p_kPa = 10 }}{stages}]\n")


def problems(text: str) -> str:
    with pytest.raises(ProgrammeError) as exc:
        parse_programme(text, "p.toml")
    return str(exc.value)


# -- the lab API -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("call, match", [
    (lambda c: c.compress(p=True), r"p = True: a boolean is not a number; must be a number in \(0, 100000\] kPa"),
    (lambda c: c.compress(p=2e5), r"p = 200000.0 kPa: must be a number in \(0, 100000\] kPa"),
    (lambda c: c.compress(p="98"), r"p = '98': must be a number"),
    (lambda c: c.compress(p=None), r"p = None: must be a number"),
    (lambda c: c.load(sigma1=50, sigma3=np.bool_(True)), r"sigma3 = .*True.*must be a number"),
    (lambda c: c.set_suction(True), r"suction = True: a boolean is not a number; must be a number in \[0, 1e\+06\]"),
    (lambda c: c.set_suction(1e12), r"suction = 1000000000000.0 kPa: must be a number in \[0, 1e\+06\] kPa"),
    (lambda c: c.set_adhesion(False), r"P_s = False: a boolean is not a number"),
    (lambda c: c.set_adhesion(math.inf), r"P_s = inf N: must be a number in \[0, 10000\] N \(not inf\)"),
    (lambda c: c.set_adhesion(2e4), r"P_s = 20000.0 N: must be a number in \[0, 10000\] N"),
    (lambda c: c.compress(p=10, duration=61.0), r"duration = 61.0: a stage duration must be a number in \(0, 60\] s"),
    (lambda c: c.compress(p=10, duration=True), r"duration = True: a stage duration a boolean is not a number"),
])
def test_cell_refuses_mistyped_and_out_of_bounds_values_before_any_step(cell, call, match):
    with pytest.raises(ValueError, match=match):
        call(cell)
    assert cell.sim.step_count == 0 and cell.stage_index == -1


@pytest.mark.parametrize("call, match", [
    (lambda c: c.hold(1.5, path="constant_sigma3", p=1000), r"p = 1000 kPa: does not apply on path 'constant_sigma3'"),
    (lambda c: c.hold(1.5, path="constant_p", sigma3=50), r"sigma3 = 50 kPa: does not apply on path 'constant_p'"),
    (lambda c: c.shear(path="constant_sigma3", axial_strain=0.01, p=100), r"p = 100 kPa: does not apply"),
    (lambda c: c.hold(stress_ratio=True), r"stress_ratio = True: a boolean is not a number"),
    (lambda c: c.hold(stress_ratio=200.0), r"stress_ratio = 200.0: must be a number in \[1, 100\]"),
    (lambda c: c.wet(increments=2.0), r"increments = 2.0: must be an integer in \[1, 1000\] \(not a float\)"),
    (lambda c: c.wet(increments=True), r"increments = True: a boolean is not a number"),
    (lambda c: c.wet(rate=-1.0), r"rate = -1.0 N/s: must be a number in \(0, 1e\+12\] N/s"),
    (lambda c: c.shear(axial_strain=0.6), r"axial_strain = 0.6: must be a number in \(0, 0.5\)"),
    (lambda c: c.shear(axial_strain=0.01, strain_rate=1e6), r"strain_rate = 1000000.0 1/s: must be a number"),
])
def test_stage_arguments_are_refused_not_ignored(cell, call, match):
    """``hold(1.5, path="constant_sigma3", p=1000)`` used to hold sigma3 and drop ``p`` silently."""
    cell.set_adhesion(5.0)
    cell.sim.p_s = 5.0
    cell.target = {"sigma1": 20.0, "sigma3": 20.0}   # a stress state to hold, without running the DEM
    steps = cell.sim.step_count
    with pytest.raises(ValueError, match=match):
        call(cell)
    assert cell.sim.step_count == steps and cell.stage_index == 0


@pytest.mark.parametrize("kw, match", [
    ({"max_stage_steps": 10**20},
     r"Fidelity.max_stage_steps = 100000000000000000000: must be an integer in \[1, 1000000000\]"),
    ({"max_stage_steps": 1e6}, r"Fidelity.max_stage_steps = 1000000.0: must be an integer .*\(not a float\)"),
    ({"record_interval": True}, r"Fidelity.record_interval = True: a boolean is not a number"),
    ({"stress_tol": True}, r"Fidelity.stress_tol = True: a boolean is not a number; must be a number in \(0, 1\)"),
    ({"servo_gain": "1"}, r"Fidelity.servo_gain = '1': must be a number in \(0, 4\]"),
    ({"n_angle_bins": 1000}, r"Fidelity.n_angle_bins = 1000: must be an integer in \[2, 360\]"),
    ({"dt": 0.0}, r"Fidelity.dt = 0.0 s: must be a number in \(0, 0.001\] s"),
])
def test_fidelity_counts_are_integers_in_bounds(kw, match):
    with pytest.raises(ValueError, match=match):
        Fidelity.quick(**kw)


# -- the specimen generator -----------------------------------------------------------------------------
@pytest.mark.parametrize("kw, match", [
    ({"n": 2}, r"n = 2 discs: must be an integer in \[80, \d+\] discs"),
    ({"n": 3}, r"n = 3 discs: must be an integer in \[80, "),
    ({"n": 79}, r"n = 79 discs: must be an integer in \[80, "),
    ({"n": 10_000_000}, r"n = 10000000 discs: needs about 37.4 GiB of memory per test, more than the budget of 4 GiB"),
    ({"n": True}, r"n = True: a boolean is not a number"),
    ({"n": 80.0}, r"n = 80.0 discs: must be an integer .*\(not a float\)"),
    ({"seed": 1.5}, r"seed = 1.5: must be an integer in \[0, 2\*\*63\) \(not a float\)"),
    ({"seed": "0"}, r"seed = '0': must be an integer in \[0, 2\*\*63\)"),
    ({"seed": None}, r"seed = None: must be an integer"),
    ({"seed": -1}, r"seed = -1: must be an integer in \[0, 2\*\*63\)"),
    ({"seed": 2**64}, r"seed = 18446744073709551616: must be an integer in \[0, 2\*\*63\)"),
    ({"e0": True}, r"e0 = True: a boolean is not a number"),
])
def test_specimen_recipe_is_typed_and_bounded(kw, match):
    """n = 2 or 3 used to crash in numpy (``high - low < 0``), seeds 1.5, "0" and None in numpy,
    2**64 in netCDF; n = 1e7 used to run out of memory silently."""
    with pytest.raises(bounds.BoundsError, match=match):
        Specimen.generate(**{"n": 80, **kw})
    with pytest.raises(bounds.BoundsError, match=match):
        Specimen.paper(**{"n": 80, **kw})


def test_smallest_specimen_generates(tmp_path):
    spec = Specimen.generate(n=bounds.DISCS_MIN, seed=0)
    assert spec.n == bounds.DISCS_MIN and abs(spec.void_ratio - 0.262) < 1e-9


def test_a_failed_library_write_leaves_no_temporary_file(tmp_path, monkeypatch):
    """A specimen whose netCDF write fails left ``<name>.nc.<pid>.tmp`` in the library."""
    monkeypatch.setenv("DEM_LAB_SPECIMENS", str(tmp_path))
    monkeypatch.setattr(Specimen, "to_dataset", lambda self: _unwritable())
    with pytest.raises(TypeError):
        Specimen.paper(n=80, seed=0)
    assert list(tmp_path.iterdir()) == []


def _unwritable():
    import xarray as xr
    return xr.Dataset(attrs={"bad": {"a dict": "is not a netCDF attribute"}})


# -- the programme checker uses the same rules ----------------------------------------------------------
@pytest.mark.parametrize("text, words", [
    (programme(specimen="seed = 18446744073709551616"),
     "specimen.seed = 18446744073709551616: must be an integer in [0, 2**63)"),
    (programme(specimen="seed = 1.5"), "specimen.seed = 1.5: must be an integer in [0, 2**63) (not a float)"),
    (programme().replace("n = 80", "n = 3"), "specimen.n = 3: must be an integer in [80, "),
    (programme().replace("n = 80", "n = 10000000"), "specimen.n = 10000000: needs about 37.4 GiB of memory per test"),
    (programme(fidelity="max_stage_steps = 100000000000000000000"),
     "fidelity.max_stage_steps = 100000000000000000000: must be an integer in [1, 1000000000]"),
    (programme(fidelity="max_stage_steps = 1e20"), "fidelity.max_stage_steps = 1e+20: must be an integer in [1, "),
    (programme(', { stage = "compress", p_kPa = true }'),
     "stages[2].p_kPa = true: a boolean is not a number; must be a number or a list of numbers (in kPa)"),
    (programme(', { stage = "load", sigma1_kPa = true, sigma3_kPa = 10 }'),
     "stages[2].sigma1_kPa = true: a boolean is not a number; must be a number in (0, 100000] kPa"),
    (programme(', { stage = "set_suction", suction_kPa = 1e12 }'),
     "stages[2].suction_kPa = 1000000000000.0: must be a number in [0, 1e+06] kPa"),
    (programme(', { stage = "hold", stress_ratio = 1.5, path = "constant_sigma3", p_kPa = 1000 }'),
     "stages[2].p_kPa = 1000.0: does not apply on path constant_sigma3"),
    (programme(', { stage = "compress", p_kPa = 10, stage_duration_s = 100 }'),
     "stages[2].stage_duration_s = 100: must be a number in (0, 60] s of physical time"),
    ("[programme]\nreplicates = 5000\n" + programme(), "programme.replicates = 5000: must be an integer in [1, 1000]"),
    ("[programme]\nreplicates = 3\n" + programme(specimen=f"seed = {2**63 - 2}"),
     f"test[0].seed = {2**63 - 2}: with replicates = 3 the seeds reach {2**63}"),
])
def test_programme_checker_refuses_what_the_api_refuses(text, words):
    assert words in problems(text)


def test_a_stage_kind_that_is_not_a_string_is_a_problem():
    """Found by tests/test_properties.py: ``stage = []`` raised TypeError (unhashable) in the checker."""
    text = programme().replace('{ stage = "set_adhesion", P_s_N = 5 }', '{ stage = [], P_s_N = 5 }')
    assert "test[0].stages[0].stage = []: unknown stage" in problems(text)


def test_an_empty_sweep_is_refused_not_dropped():
    """Found by tests/test_properties.py: an empty [test.sweep] table used to drop the test silently,
    leaving a programme of no tests."""
    text = programme() + "[test.sweep]\n"
    assert "test[0].sweep = {}: must be a table of name = [values], at least one" in problems(text)


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(min_value=-10**30, max_value=10**30),
                 st.booleans(), st.none(), st.text(max_size=5)))
def test_a_bound_accepts_exactly_the_typed_values_in_its_range(value):
    """Property: every bound either returns the value as int/float within its range, or raises
    BoundsError naming the value; the programme checker agrees with the API on set_suction."""
    for bound in (bounds.STRESS_KPA, bounds.SUCTION_KPA, bounds.P_S_N, bounds.SEED, bounds.STEPS, bounds.DURATION_S):
        try:
            v = bound.check("x", value)
        except bounds.BoundsError as exc:
            assert str(exc).startswith(f"x = {value!r}")
            assert not bound.accepts(value)
            continue
        assert not isinstance(value, bool) and type(v) is (int if bound.integer else float)
        assert (bound.lo < v if bound.lo_open else bound.lo <= v) and (v < bound.hi if bound.hi_open else v <= bound.hi)
    toml_value = {True: "true", False: "false"}.get(value) if isinstance(value, bool) else None
    if toml_value is None and isinstance(value, float) and math.isfinite(value):
        toml_value = repr(value)
    elif toml_value is None and isinstance(value, int):
        toml_value = str(value)
    if toml_value is not None:
        text = programme(f', {{ stage = "set_suction", suction_kPa = {toml_value} }}')
        try:
            parse_programme(text, "p.toml")
            checker_ok = True
        except ProgrammeError:
            checker_ok = False
        assert checker_ok == bounds.SUCTION_KPA.accepts(value)


# -- the docs list the module's bounds ------------------------------------------------------------------
def test_docs_list_every_bound_with_its_interval():
    """docs/limits.md has one table row per Bound of dem_lab.bounds with the module's interval."""
    text = (ROOT / "docs" / "limits.md").read_text()
    rows = {m[0]: m[1:] for m in re.findall(r"^\| `([A-Z_0-9]+)` \| [^|]+\| `([^`]+)` \| (.*) \|$", text, flags=re.M)}
    declared = {name: b for name, b in vars(bounds).items() if isinstance(b, bounds.Bound)}
    assert set(rows) == set(declared)
    for name, b in declared.items():
        assert rows[name] == (b.interval(), b.why or "no physical upper limit; must be finite"), name
    assert f"{bounds.MEMORY_PER_DISC} bytes per disc" in text and f"{bounds.DISCS_MIN} discs" in text
