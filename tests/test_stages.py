"""The stage registry (``dem_lab.stages``) against the layers that read it.

Each side is read on its own terms: the cell's stages from the source of ``TriaxialCell`` (the kinds
it begins) and its methods' signatures, the programme's from ``paths.schema.STAGE_KEYS``; a stage
or key that one side gains and the other lacks fails here.
"""

from __future__ import annotations

import inspect
import re

import pytest
from dem_lab.paths import schema
from dem_lab.paths.programme import parse_programme
from dem_lab.reports import labdata

from dem_lab import Fidelity, Specimen, TriaxialCell, stages
from dem_lab.cell import records, triaxial

NUMBER_TYPES = ("", "number|numbers", "numbers")


def cell_stage_kinds() -> set[str]:
    """The kinds the cell's source begins (``self._begin("kind")``), read from the source text."""
    return set(re.findall(r'self\._begin\("(\w+)"\)', inspect.getsource(triaxial)))


def method_keywords(kind: str) -> set[str]:
    return set(inspect.signature(getattr(TriaxialCell, kind)).parameters) - {"self"}


def test_the_schema_and_the_cell_have_the_same_stage_kinds():
    assert set(schema.STAGE_KEYS) == cell_stage_kinds() == set(stages.STAGES)


@pytest.mark.parametrize("kind", sorted(schema.STAGE_KEYS))
def test_every_schema_key_feeds_a_keyword_of_the_cell_method_and_every_keyword_has_a_key(kind):
    declared = {p.key: p for p in stages.STAGES[kind].params}
    assert set(schema.STAGE_KEYS[kind]) == set(declared)
    fed = {declared[k].arg for k in schema.STAGE_KEYS[kind]} - {None}
    assert fed == method_keywords(kind)


@pytest.mark.parametrize("kind", sorted(schema.STAGE_KEYS))
def test_schema_keys_carry_the_declared_bound_and_unit(kind):
    for key, k in schema.STAGE_KEYS[kind].items():
        p = stages.STAGES[kind].param(key)
        assert k.required == p.required and k.choices == p.choices
        if p.type in NUMBER_TYPES:
            assert k.bound is p.bound
            assert k.suffix == p.suffix and (key.endswith(f"_{p.suffix}") if p.suffix else True)
        if p.type == "duration":
            assert k.type == "duration" and kind in schema.DURATION_STAGES


def test_duration_stages_are_the_stages_whose_method_takes_a_duration():
    assert set(schema.DURATION_STAGES) == {k for k in stages.STAGES if "duration" in method_keywords(k)}


def test_the_declared_servo_programme_says_which_stages_step():
    """A kind declared without DEM steps (``controls == ("none",)``) is a plain method; every other
    is a generator of step requests (``_stepping``)."""
    for name, kind in stages.STAGES.items():
        assert hasattr(getattr(TriaxialCell, name), "steps") == (kind.controls != ("none",)), name
        assert set(kind.controls) <= set(stages.CONTROLS)


def test_a_stage_that_ends_with_an_undeclared_reason_is_refused(cell_factory):
    cell = cell_factory()
    cell._begin("set_adhesion")
    with pytest.raises(RuntimeError, match="not one of the end reasons"):
        cell._record(end=True, reason="strain")
    cell._record(end=True, reason="set")
    assert list(cell.results.end_reason.values) == ["set"]


def test_the_one_driver_checks_before_each_step_call_and_stops_there(cell_factory):
    """``batch.drive`` with a ``check``: called once before each DEM step call; what it raises ends the
    drive between two calls, with the steps so far run."""
    from dem_lab.cell.batch import drive

    cell = cell_factory()
    cell.compiled_loop = False  # one DEM step call per servo interval (the compiled loop runs to a record)
    calls = []

    def check():
        calls.append(cell.sim.step_count)
        if len(calls) == 3:
            raise KeyboardInterrupt("stop")
    with pytest.raises(KeyboardInterrupt):
        drive(cell, cell.stage_steps("compress", p=20.0), check)
    step = cell.fidelity.servo_interval
    assert calls == [0, step, 2 * step] and cell.sim.step_count == 2 * step


def test_lab_csv_and_runner_and_records_read_the_registry():
    assert set(labdata.STAGES) <= set(stages.STAGES)
    assert {"compress", "wet", "shear"} <= set(labdata.STAGES)
    assert set(stages.BOND_STAGES) == {"set_suction", "set_adhesion"}
    for reason in stages.END_REASONS:
        assert reason in records.RECORD_VARS["end_reason"][1]
    for kind in stages.STAGES.values():
        assert set(kind.ends) <= set(stages.END_REASONS)


@pytest.fixture(scope="module")
def cell_factory():
    spec = Specimen.generate(n=80, seed=0)

    def make(p_s=5.0, suction=float("nan")):
        cell = TriaxialCell(spec, fidelity=Fidelity.quick(), progress=False)
        cell.sim.p_s, cell.suction = p_s, suction
        cell.target = {"sigma1": 10.0, "sigma3": 10.0}   # a stress state to start from, without steps
        return cell
    return make


#: valid values of the other required keywords of a stage
VALID = {"compress": {"p": 10.0}, "load": {"sigma1": 10.0, "sigma3": 10.0},
         "hold": {"stress_ratio": 1.2, "path": "constant_p"}, "shear": {"path": "constant_p", "axial_strain": 0.01}}


def _params_with_bounds():
    for kind in stages.STAGES.values():
        for p in kind.params:
            if p.bound is not None and p.arg is not None:
                yield kind.name, p


@pytest.mark.parametrize("kind, param", list(_params_with_bounds()), ids=lambda v: getattr(v, "key", v))
def test_the_cell_refuses_what_the_schema_refuses(kind, param, cell_factory):
    """A value beyond the declared bound is refused by the programme checker and by the cell, each
    naming the key or keyword."""
    bad = param.bound.hi * 2 + 1
    table = {"stage": kind, param.key: bad}
    problems = schema.Problems()
    schema.check_stage(table, "s", problems)
    assert any(f"s.{param.key} = " in p for p in problems), problems
    suction = 50.0 if param.key.endswith("kPa_per_s") else float("nan")
    cell = cell_factory(suction=suction)
    kwargs = dict(VALID.get(kind, {}))
    if param.arg == "sigma3" and kind in ("hold", "shear"):
        kwargs["path"] = "constant_sigma3"   # sigma3 applies on that path only
    kwargs.pop(param.arg, None)
    name = "P_s" if param.arg == "p_s" else param.arg
    with pytest.raises(ValueError, match=rf"\b{name} = "):
        getattr(cell, kind)(**kwargs, **{param.arg: bad})


def test_a_programme_stage_becomes_the_cell_call_its_keys_declare():
    prog = parse_programme("""
[[test]]
id = "t"
figures = "x"
stages = [{ stage = "set_adhesion", P_s_N = 5 }, { stage = "compress", p_kPa = 20, via_kPa = [5] },
          { stage = "hold", stress_ratio = 1.5, path = "constant_p", p_kPa = 30 },
          { stage = "wet", rate_N_per_s = 100, stage_duration_s = 0.01 },
          { stage = "shear", path = "constant_p", axial_strain = 0.02, strain_rate_per_s = 3 }]
""")
    got = [(s.kind, s.kwargs, s.label) for s in prog.tests[0].stages]
    assert got == [
        ("set_adhesion", {"p_s": 5}, "set_adhesion P_s = 5 N"),
        ("compress", {"p": 5.0}, "compress p = 5 kPa"),
        ("compress", {"p": 20}, "compress p = 20 kPa"),
        ("hold", {"stress_ratio": 1.5, "path": "constant_p", "p": 30}, "hold ratio 1.5 (constant_p)"),
        ("wet", {"rate": 100, "duration": 0.01}, "wet"),
        ("shear", {"path": "constant_p", "axial_strain": 0.02, "strain_rate": 3}, "shear constant_p +0.02"),
    ]
