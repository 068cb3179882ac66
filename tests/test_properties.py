"""Property-based tests (Hypothesis): generated inputs to the programme parser, the lab-CSV reader and
the env's action handling each give a valid result or the documented error, never another exception.

* programme text -> a ``Programme`` whose stage arguments the cell accepts (``dem_lab.bounds``), or
  ``ProgrammeError`` with one problem per line;
* lab CSV -> tests with finite or missing numbers and known stages, or ``LabDataError``;
* env action -> a float64 ``(3,)`` action in ``[-1, 1]`` and a command within the env's bounds, or
  ``ValueError``.
"""

from __future__ import annotations

import math
import os

import numpy as np
from dem_lab.envs import spaces
from dem_lab.envs.config import EnvConfig
from dem_lab.paths import parse_programme
from dem_lab.paths.programme import Programme
from dem_lab.paths.schema import ProgrammeError
from dem_lab.reports import read_lab_csv
from dem_lab.reports.labdata import PLAUSIBLE, STAGES, LabDataError
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from dem_lab import bounds

# The default run is derandomized (the same examples every time, so CI never fails at random);
# DEM_LAB_HYPOTHESIS_EXAMPLES=N searches N fresh random examples per property instead.
_SEARCH = int(os.environ.get("DEM_LAB_HYPOTHESIS_EXAMPLES", "0"))
SETTINGS = settings(max_examples=_SEARCH or 250, deadline=None, derandomize=not _SEARCH, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

# ----------------------------------------------------------------------------- a tiny TOML writer
KEYS = ["id", "figures", "stage", "p_kPa", "P_s_N", "suction_kPa", "sigma1_kPa", "sigma3_kPa", "stress_ratio",
        "path", "increments", "axial_strain", "via_kPa", "stage_duration_s", "replicates", "seed", "n", "e0",
        "rate_N_per_s", "max_stage_steps", "p", "sweep", "x"]
STAGE_KINDS = ["set_adhesion", "set_suction", "compress", "load", "hold", "wet", "shear", "squeeze"]


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"


WORDS = ["", "98", "constant_p", "constant_sigma3", "equilibrium", "{P}", "x{P}y"]
scalars = st.one_of(st.booleans(), st.integers(-10**25, 10**25), st.floats(allow_nan=True),
                    st.sampled_from(WORDS + STAGE_KINDS), st.text(max_size=6))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                       st.dictionaries(st.sampled_from(KEYS), inner, max_size=3)),
                      max_leaves=6)
numbers = st.one_of(st.floats(allow_nan=True), st.integers(-10**6, 10**22), st.booleans())


stress = st.floats(0.5, 2000)


@st.composite
def valid_stages(draw) -> list[dict]:
    """A stage sequence the checker must accept: adhesion, a compression, then loading, holding,
    shearing and at most one wetting in any order."""
    stages = []
    wet = False
    path = draw(st.sampled_from(["constant_p", "constant_sigma3"]))   # one stress path per test
    for kind in draw(st.lists(st.sampled_from(["compress", "load", "hold", "wet", "shear"]), max_size=3)):
        if kind == "compress":
            stages.append({"stage": kind, "p_kPa": draw(st.one_of(stress, st.lists(stress, min_size=1, max_size=3)))})
        elif kind == "load":
            stages.append({"stage": kind, "sigma1_kPa": draw(stress), "sigma3_kPa": draw(stress)})
        elif kind == "hold":
            stages.append({"stage": kind, "stress_ratio": draw(st.floats(1, 3)), "path": path})
        elif kind == "wet" and not wet:
            wet = True
            stages.append({"stage": kind, "increments": draw(st.integers(1, 3))})
        elif kind == "shear":
            stages.append({"stage": kind, "path": path, "axial_strain": draw(st.floats(0.001, 0.1))})
        if kind in ("compress", "load", "hold") and draw(st.booleans()):
            stages[-1]["stage_duration_s"] = draw(st.one_of(st.floats(1e-4, 60), st.just("equilibrium")))
    return stages


@st.composite
def programme_doc(draw) -> dict:
    """A programme (as nested dicts) that the checker must accept."""
    doc = {"programme": {"name": "p", "replicates": draw(st.integers(1, 3))},
           "specimen": {"n": draw(st.integers(80, 2000)), "seed": draw(st.integers(0, 2**62))},
           "fidelity": {"max_stage_steps": draw(st.integers(1, 10**9)), "stress_tol": draw(st.floats(0.001, 0.5))},
           "test": []}
    if draw(st.booleans()):
        doc["programme"]["stage_duration_s"] = draw(st.floats(1e-4, 60))
    for i in range(draw(st.integers(1, 2))):
        sweep = draw(st.booleans())
        bond = "{P}" if sweep else draw(st.floats(0.5, 50))
        test = {"id": f"t{i}_{{P}}" if sweep else f"t{i}", "figures": "6a",
                "stages": [{"stage": "set_adhesion", "P_s_N": bond}, {"stage": "compress", "p_kPa": draw(stress)}]
                + draw(valid_stages())}
        if sweep:
            test["sweep"] = {"P": draw(st.lists(st.integers(1, 50), min_size=1, max_size=3, unique=True))}
        doc["test"].append(test)
    return doc


def toml_text(doc: dict) -> str:
    """TOML of a document: plain keys first, then tables, then ``[[test]]`` tables when ``test`` is a
    list of tables (otherwise it is a plain key, as a mutation may make it)."""
    tests = doc.get("test")
    as_tables = isinstance(tests, list) and tests and all(isinstance(t, dict) for t in tests)
    plain = {k: v for k, v in doc.items() if not isinstance(v, dict) and not (k == "test" and as_tables)}
    lines = [f"{k} = {toml_value(v)}" for k, v in plain.items()]
    for table, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"[{table}]")
            lines += [f"{k} = {toml_value(x)}" for k, x in v.items()]
    for test in tests if as_tables else []:
        lines.append("[[test]]")
        lines += [f"{k} = {toml_value(v)}" for k, v in test.items() if k != "sweep" or not isinstance(v, dict)]
        if isinstance(test.get("sweep"), dict):
            lines.append("[test.sweep]")
            lines += [f"{k} = {toml_value(v)}" for k, v in test["sweep"].items()]
    return "\n".join(lines) + "\n"


def locations(obj, where=()):
    """Every (path, value) of a nested dict/list document."""
    yield where, obj
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from locations(v, (*where, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from locations(v, (*where, i))


@st.composite
def mutated_programme(draw) -> str:
    """A valid programme with one value replaced by anything, one key added or one removed."""
    doc = draw(programme_doc())
    spots = [w for w, _ in locations(doc) if w]
    where = draw(st.sampled_from(spots))
    parent = doc
    for k in where[:-1]:
        parent = parent[k]
    action = draw(st.sampled_from(["replace", "add", "remove"]))
    if action == "replace":
        parent[where[-1]] = draw(st.one_of(numbers, values))
    elif action == "add" and isinstance(parent, dict):
        parent[draw(st.sampled_from(KEYS))] = draw(st.one_of(numbers, values))
    elif isinstance(parent, dict):
        del parent[where[-1]]
    else:
        parent.pop(where[-1])
    return toml_text(doc)


def assert_cell_accepts(prog: Programme) -> None:
    """Every stage argument of a checked programme is within the bounds the cell checks."""
    rules = {"p": bounds.STRESS_KPA, "sigma1": bounds.STRESS_KPA, "sigma3": bounds.STRESS_KPA,
             "p_s": bounds.P_S_N, "suction": bounds.SUCTION_KPA, "stress_ratio": bounds.STRESS_RATIO,
             "axial_strain": bounds.AXIAL_STRAIN, "strain_rate": bounds.STRAIN_RATE_PER_S,
             "increments": bounds.WET_INCREMENTS}
    assert bounds.DISCS.accepts(prog.specimen["n"]) and bounds.E0.accepts(prog.specimen["e0"])
    for t in prog.tests:
        assert bounds.SEED.accepts(t.seed)
        for s in t.stages:
            for key, value in s.kwargs.items():
                if key in rules:
                    assert rules[key].accepts(value), (s, key, value)
                elif key == "duration":
                    assert bounds.check_duration("duration", value) == value
                elif key == "path":
                    assert value in ("constant_p", "constant_sigma3")
            if s.kind in ("hold", "shear"):
                assert not ({"p", "sigma3"} <= set(s.kwargs))


@SETTINGS
@given(programme_doc())
def test_valid_programmes_are_accepted_with_arguments_the_cell_accepts(doc):
    assert_cell_accepts(parse_programme(toml_text(doc), "gen.toml"))


@SETTINGS
@given(mutated_programme())
def test_programme_parser_gives_a_programme_or_a_programme_error(text):
    try:
        prog = parse_programme(text, "gen.toml")
    except ProgrammeError as exc:
        assert exc.problems and all("\n" not in p for p in exc.problems)
        assert all(line.startswith("gen.toml: ") for line in str(exc).splitlines())
        return
    assert isinstance(prog, Programme) and prog.tests
    assert_cell_accepts(prog)


@SETTINGS
@given(st.text(max_size=300))
def test_programme_parser_on_arbitrary_text(text):
    try:
        assert_cell_accepts(parse_programme(text, "gen.toml"))
    except ProgrammeError as exc:
        assert all(line.startswith("gen.toml: ") for line in str(exc).splitlines())


# ----------------------------------------------------------------------------- lab CSV
COLUMNS = ["test_id", "stage", "p [kPa]", "p [MPa]", "q [kPa]", "s [kPa]", "e [1]", "e [-]", "eps1 [%]",
           "eps3 [%]", "epsv [%]", "epsv [1]", "p [psi]", "colour", "q", "x [y]"]
cells = st.one_of(st.sampled_from(["", "nan", "NA", "1e999", "-0", "abc", "T1", "T2"] + list(STAGES)),
                  st.floats(allow_nan=True).map(repr), st.integers(-10**6, 10**6).map(str),
                  st.text(alphabet=st.characters(blacklist_categories=["Cs"]), max_size=4))


LAB_BASE = ["test_id", "stage", "p [kPa]", "q [kPa]", "s [kPa]", "e [1]", "eps1 [%]", "eps3 [%]", "epsv [%]"]
UNIT_CHOICES = {"p": ["kPa", "Pa", "MPa"], "q": ["kPa", "MPa"], "s": ["kPa"], "e": ["1", "-"], "eps1": ["%", "1"],
                "eps3": ["%", "-"], "epsv": ["%", "1"]}
# (column, unit) -> a physically plausible range of values as written (docs/lab_csv.md, "Plausibility")
PLAUSIBLE_AS_WRITTEN = {("p", "kPa"): (0, 2000), ("p", "Pa"): (0, 2e6), ("p", "MPa"): (0, 2),
                        ("q", "kPa"): (-100, 2000), ("q", "MPa"): (-0.1, 2), ("s", "kPa"): (0, 2000),
                        ("e", "1"): (0.01, 5), ("e", "-"): (0.01, 5), **{(n, "%"): (-100, 100) for n in UNIT_CHOICES},
                        **{(n, u): (-1, 1) for n in UNIT_CHOICES for u in ("1", "-") if n.startswith("eps")}}


@st.composite
def lab_rows(draw) -> list[list[str]]:
    """A valid lab CSV as rows of cells: columns in any order, any listed unit, numbers or empty cells,
    sometimes an unknown column."""
    names = draw(st.permutations(["test_id", "stage", *UNIT_CHOICES]))
    units = {n: draw(st.sampled_from(UNIT_CHOICES[n])) for n in UNIT_CHOICES}
    header = [n if n in ("test_id", "stage") else f"{n} [{units[n]}]" for n in names]
    if draw(st.booleans()):
        header.append("operator")
    rows = [header]

    def value(name):
        lo, hi = PLAUSIBLE_AS_WRITTEN.get((name, units.get(name)), (-100, 2000))
        return draw(st.one_of(st.floats(lo, hi).map(repr), st.just(""), st.just("NA")))
    for _ in range(draw(st.integers(1, 4))):
        rows.append([draw(st.sampled_from(["T1", "T2"])) if h == "test_id" else draw(st.sampled_from(STAGES))
                     if h == "stage" else value(h.split(" [")[0]) for h in header])
    return rows


def csv_text(rows) -> str:
    return "\n".join(",".join(f'"{c}"' if "," in c else c for c in row) for row in rows) + "\n"


@st.composite
def mutated_lab(draw) -> str:
    """A valid lab CSV with one change: a cell, a header, a row length, a repeated column, or junk."""
    rows = draw(lab_rows())
    r = draw(st.integers(0, len(rows) - 1))
    c = draw(st.integers(0, len(rows[0]) - 1))
    action = draw(st.sampled_from(["cell", "header", "shorter", "longer", "repeat", "no rows", "line"]))
    if action in ("cell", "header"):
        rows[0 if action == "header" else r][c] = draw(cells)
    elif action == "shorter":
        rows[r] = rows[r][:-1]
    elif action == "longer":
        rows[r] = [*rows[r], draw(cells)]
    elif action == "repeat":
        rows = [[*row, row[c]] for row in rows]
    elif action == "no rows":
        rows = rows[:1]
    else:
        rows.insert(r, [draw(st.text(max_size=12))])
    return csv_text(rows)


def _check_lab(path) -> None:
    try:
        tests = read_lab_csv(path)
    except LabDataError as exc:
        assert str(path) in str(exc)
        return
    assert tests
    for t in tests:
        assert set(t.rec["stage"]) <= set(STAGES)
        for k in ("p", "q", "e", "eps1", "eps3", "epsv"):
            v = np.asarray(t.rec[k], dtype=float)
            assert np.all(np.isfinite(v) | np.isnan(v))
            assert all(PLAUSIBLE[k].accepts(x) for x in v[np.isfinite(v)]), (k, v)   # docs/lab_csv.md


@SETTINGS
@given(lab_rows())
def test_valid_lab_csv_is_read(tmp_path_factory, rows):
    path = tmp_path_factory.mktemp("lab") / "gen.csv"
    path.write_text(csv_text(rows), encoding="utf-8")
    tests = read_lab_csv(path)
    assert sum(len(t.rec["stage"]) for t in tests) == len(rows) - 1
    _check_lab(path)


@SETTINGS
@given(mutated_lab())
def test_lab_csv_reader_gives_tests_or_a_lab_data_error(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("lab") / "gen.csv"
    path.write_text(text, encoding="utf-8")
    _check_lab(path)


@SETTINGS
@given(st.binary(max_size=200))
def test_lab_csv_reader_on_arbitrary_bytes(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("lab") / "gen.csv"
    path.write_bytes(b"test_id,stage,p [kPa],q [kPa],s [kPa],e [1],eps1 [%],eps3 [%],epsv [%]\n" + data)
    _check_lab(path)


# ----------------------------------------------------------------------------- env actions
dtypes = st.one_of(hnp.floating_dtypes(), hnp.integer_dtypes(), hnp.unsigned_integer_dtypes(), hnp.boolean_dtypes(),
                   hnp.complex_number_dtypes(), st.just(np.dtype("U3")))
array_actions = dtypes.flatmap(lambda dt: hnp.arrays(dt, st.sampled_from([(3,), (2,), (4,), (3, 1), ()])))
list_actions = st.lists(st.one_of(st.floats(allow_nan=True), st.integers(-10**30, 10**30), st.booleans(),
                                  st.none(), st.text(max_size=2), st.complex_numbers()), min_size=0, max_size=4)
CONFIG = EnvConfig()


@SETTINGS
@given(st.one_of(array_actions, list_actions), st.floats(5, 400), st.floats(5, 400), st.floats(0, 300))
def test_env_action_gives_a_bounded_command_or_a_value_error(action, sigma1, sigma3, suction):
    try:
        a, clipped = spaces.clip_action(action)
    except ValueError:
        kind = np.asarray(action).dtype.kind if not isinstance(action, list) or action else "f"
        shape = np.shape(action) if kind in "fiu" else None
        assert kind not in "fiu" or shape != (3,)
        return
    assert a.dtype == np.float64 and a.shape == (3,) and np.all(np.abs(a) <= 1.0)
    assert isinstance(clipped, bool)
    s1, s3, s, limited = spaces.command(a, CONFIG, sigma1, sigma3, suction)
    assert CONFIG.stress_min <= s1 <= CONFIG.stress_max and CONFIG.stress_min <= s3 <= CONFIG.stress_max
    assert 0.0 <= s <= CONFIG.suction_max and isinstance(limited, bool)
