"""Programme files (docs/programmes.md) are checked before anything runs: every malformed input is
refused with a message naming the file, the key path and the value; the shipped programmes
(paths/quick.toml, paths/programmes/*.toml, seed figures 6-13) are valid at both scales."""

from __future__ import annotations

from pathlib import Path

import pytest
from dem_lab.paths import ProgrammeError, load_programme, parse_programme, validate_file
from dem_lab.paths.cli_run import shipped

GOOD = """
[programme]
name = "t"
[specimen]
seed = 3
[scale.quick.specimen]
n = 80
[[test]]
id = "iso"
figures = "6a"
stages = [
    { stage = "set_adhesion", P_s_N = 5 },
    { stage = "compress", p_kPa = 98, via_kPa = [1, 10, 50, 200] },
]
"""


def bad(text: str, tmp_path: Path) -> str:
    """The message of the ProgrammeError raised for ``text`` written to a file."""
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ProgrammeError) as err:
        load_programme(f)
    msg = str(err.value)
    assert str(f) in msg
    return msg


def with_stage(stage: str, extra: str = "") -> str:
    return GOOD.replace('{ stage = "compress", p_kPa = 98, via_kPa = [1, 10, 50, 200] },',
                        f'{{ stage = "compress", p_kPa = 98 }},\n    {stage},') + extra


def test_good_programme_expands_compress_steps():
    prog = parse_programme(GOOD, "good.toml")
    (t,) = prog.tests
    assert [s.label for s in t.stages] == ["set_adhesion P_s = 5 N", "compress p = 1 kPa", "compress p = 10 kPa",
                                           "compress p = 50 kPa", "compress p = 98 kPa"]
    assert t.attrs == {"path": "isotropic", "initial_P_s": 5.0, "wet_p": None, "wet_stress_ratio": None,
                       "figures": "6a", "stage_duration": "equilibrium", "replicate": 0, "replicates": 1,
                       "replicate_of": "iso"}
    assert prog.specimen == {"n": 80, "seed": 3, "e0": 0.262} and t.seed == 3
    assert prog.fidelity.record_interval == 2000    # Fidelity.quick()
    paper = parse_programme(GOOD, "good.toml", "paper")
    assert paper.specimen["n"] == 5443 and paper.fidelity.dt == 2e-7


@pytest.mark.parametrize("stage, key, value, words", [
    ('{ stage = "squeeze", p_kPa = 98 }', "test[0].stages[2].stage", "'squeeze'", "unknown stage"),
    ('{ stage = "compress", p = 98 }', "test[0].stages[2].p", "98", "write p_kPa"),
    ('{ stage = "compress", p_MPa = 0.098 }', "test[0].stages[2].p_MPa", "0.098", "write p_kPa"),
    ('{ stage = "set_adhesion", P_s = 5.0 }', "test[0].stages[2].P_s", "5.0", "write P_s_N"),
    ('{ stage = "compress", p_kPa = -98 }', "test[0].stages[2].p_kPa", "-98", "(0, 100000] kPa"),
    ('{ stage = "compress", p_kPa = [1, -5] }', "test[0].stages[2].p_kPa[1]", "-5", "(0, 100000] kPa"),
    ('{ stage = "compress", p_kPa = "98" }', "test[0].stages[2].p_kPa", "'98'", "must be a number"),
    ('{ stage = "wet", increments = 2.5 }', "test[0].stages[2].increments", "2.5", "integer"),
    ('{ stage = "wet", increments = true }', "test[0].stages[2].increments", "true", "integer"),
    ('{ stage = "shear", path = "constant_q", axial_strain = 0.1 }', "test[0].stages[2].path", "'constant_q'",
     "constant_p, constant_sigma3"),
    ('{ stage = "shear", path = "constant_p", axial_strain = 0.7 }', "test[0].stages[2].axial_strain", "0.7",
     "(0, 0.5)"),
    ('{ stage = "hold", stress_ratio = 1.5, path = "constant_p", colour = "red" }',
     "test[0].stages[2].colour", "'red'", "unknown key"),
    ('{ stage = "wet", rate_kPa_per_s = 10.0 }', "test[0].stages[2].rate_kPa_per_s", "10.0",
     "write rate_N_per_s"),
    ('{ stage = "shear", path = "constant_sigma3", axial_strain = 0.1, p_kPa = 196 }',
     "test[0].stages[2].p_kPa", "196", "does not apply"),
])
def test_bad_stage_named_with_key_and_value(tmp_path, stage, key, value, words):
    msg = bad(with_stage(stage), tmp_path)
    assert f"{key} = {value}" in msg and words in msg, msg


def test_missing_keys_are_named(tmp_path):
    msg = bad(with_stage('{ stage = "shear", path = "constant_p" }'), tmp_path)
    assert "test[0].stages[2].axial_strain is missing" in msg
    msg = bad(GOOD.replace('id = "iso"', ""), tmp_path)
    assert "test[0].id is missing" in msg
    msg = bad(GOOD.replace('{ stage = "set_adhesion", P_s_N = 5 },', '{ P_s_N = 5 },'), tmp_path)
    assert "test[0].stages[0].stage is missing" in msg


def test_unknown_and_wrong_type_keys_everywhere(tmp_path):
    msg = bad(GOOD + '\n[fidelity]\ndt = 1e-7\nwet_increments = "ten"\n', tmp_path)
    assert "fidelity.dt = 1e-07: wrong or missing unit" in msg and "write dt_s" in msg
    assert "fidelity.wet_increments = 'ten': must be an integer" in msg
    msg = bad(GOOD.replace('figures = "6a"', 'figures = 6\ncolour = "red"'), tmp_path)
    assert "test[0].figures = 6: must be a string" in msg and "test[0].colour = 'red': unknown key" in msg
    msg = bad(GOOD + "\n[material]\nthickness = 0.01\n[scale.huge]\n", tmp_path)
    assert "material.thickness = 0.01" in msg and "write thickness_m" in msg
    assert "scale.huge = {}: unknown scale" in msg
    msg = bad(GOOD.replace("[scale.quick.specimen]\nn = 80", "[scale.paper.specimen]\nn = -1"), tmp_path)
    assert "scale.paper.specimen.n = -1" in msg
    msg = bad("tests = 1\n" + GOOD, tmp_path)
    assert "tests = 1: unknown top-level key" in msg


def test_stage_order_and_stated_attrs_are_checked(tmp_path):
    msg = bad(GOOD.replace('{ stage = "set_adhesion", P_s_N = 5 },', '{ stage = "wet" },'), tmp_path)
    assert "test[0].stages[0].stage = 'wet': needs a stress state" in msg
    msg = bad(with_stage('{ stage = "wet" }').replace("P_s_N = 5", "P_s_N = 0"), tmp_path)
    assert "test[0].stages[2].stage = 'wet': nothing to release" in msg
    msg = bad(with_stage('{ stage = "wet", increments = 2, rate_N_per_s = 1 }'), tmp_path)
    assert "test[0].stages[2].rate_N_per_s = 1.0: give either increments or a rate" in msg
    msg = bad(with_stage('{ stage = "wet" }').replace('figures = "6a"', 'figures = "6b"\nwet_p_kPa = 50'), tmp_path)
    assert "test[0].wet_p_kPa = 50.0: the stages give 98 kPa" in msg


def test_toml_syntax_error_names_the_file(tmp_path):
    msg = bad(GOOD.replace('figures = "6a"', 'figures = "6a'), tmp_path)
    assert "not valid TOML" in msg


def test_sweep_expands_with_derived_ids(tmp_path):
    text = GOOD.replace('id = "iso"', 'id = "iso_Ps{P}_{s}"').replace("P_s_N = 5", 'P_s_N = "{P}"')
    text = text.replace("p_kPa = 98,", 'p_kPa = "{s}",') + "[test.sweep]\nP = [0, 2.5]\ns = [50, 98]\n"
    prog = parse_programme(text, "s.toml")
    assert [t.test_id for t in prog.tests] == ["iso_Ps0_50", "iso_Ps0_98", "iso_Ps2.5_50", "iso_Ps2.5_98"]
    t = prog.test("iso_Ps2.5_50")
    assert t.sweep == {"P": 2.5, "s": 50} and t.attrs["initial_P_s"] == 2.5
    assert t.stages[-1].kwargs == {"p": 50.0}
    plain = parse_programme(text.replace('id = "iso_Ps{P}_{s}"', 'id = "iso"'), "s.toml")
    assert plain.tests[0].test_id == "iso_P0_s50"
    msg = bad(text.replace('"{s}"', '"{pressure}"'), tmp_path)
    assert "test[0]{P=0,s=50}.stages[1].p_kPa = '{pressure}': unknown sweep variable 'pressure'" in msg
    msg = bad(text.replace('"{s}"', "98").replace("iso_Ps{P}_{s}", "iso_Ps{P}"), tmp_path)
    assert "test[0].sweep.s = [50, 98]: not used" in msg
    assert "test[0]{P=0,s=98}.id = 'iso_Ps0': duplicate test id (also test[0]{P=0,s=50})" in msg
    msg = bad(text.replace("s = [50, 98]", "s = []"), tmp_path)
    assert "test[0].sweep.s = []: must be a non-empty list" in msg
    msg = bad(text.replace('P = [0, 2.5]', 'P = [0, -1]'), tmp_path)
    assert "test[0]{P=-1,s=50}.stages[0].P_s_N = -1: must be a number in [0, 10000] N" in msg


def test_duplicate_ids_refused(tmp_path):
    msg = bad(GOOD + GOOD[GOOD.index("[[test]]"):], tmp_path)
    assert "test[1].id = 'iso': duplicate test id" in msg


@pytest.mark.parametrize("name", sorted(shipped()))
def test_shipped_programmes_are_valid_at_both_scales(name):
    progs = validate_file(shipped()[name])
    quick, paper = progs["quick"], progs["paper"]
    assert paper.specimen["n"] == 5443 and paper.fidelity.dt == 2e-7
    periodic = quick.specimen.get("boundary") == "periodic"     # a periodic cell is a soil element from 200 discs
    assert (200 if periodic else 400) <= quick.specimen["n"] <= 800
    assert [t.test_id for t in quick.tests] == [t.test_id for t in paper.tests]
    for t in quick.tests:
        assert t.attrs["figures"] and t.attrs["path"] in ("isotropic", "constant_p", "constant_sigma3")
        if any(s.kind == "wet" for s in t.stages):
            assert (t.attrs["wet_p"] if t.attrs["path"] == "isotropic" else t.attrs["wet_stress_ratio"]) is not None


def test_quick_programme_covers_every_figure_and_suction_mode():
    prog = load_programme(shipped()["quick"])
    figs = {f for t in prog.tests for f in t.attrs["figures"].split(",")}
    assert figs >= {"6a", "6b", "7", "8", "9", "10", "11", "12", "13"}
    assert any(s.kind == "set_suction" for t in prog.tests for s in t.stages)
    assert any(t.sweep for t in prog.tests)


def test_quick_programme_is_the_main_job_element():
    """The main job scores every claim on 6 or more periodic cells of 200 discs (docs/physics.md,
    "Representativeness": the periodic collapse has converged from 200 discs); its Fig. 6b/7 wetting
    tests are loaded at constant rate and held to equilibrium (docs/reproduction.md), the rest 1 ms stages."""
    quick = validate_file(shipped()["quick"])["quick"]
    assert quick.specimen["boundary"] == "periodic" and quick.specimen["n"] == 200
    assert {t.attrs["replicates"] for t in quick.tests} == {6, 10, 12}
    rate = [t for t in quick.tests if any("inertial_number" in s.kwargs for s in t.stages)]
    assert {f for t in rate for f in t.attrs["figures"].split(",")} == {"6b", "7"}
    assert {t.attrs["stage_duration"] for t in rate} == {"equilibrium"}
    assert {t.attrs["stage_duration"] for t in quick.tests if t not in rate} == {0.001}


def test_stage_duration_at_programme_test_and_stage_level():
    text = GOOD.replace('name = "t"', 'name = "t"\nstage_duration_s = 0.01').replace(
        '{ stage = "compress", p_kPa = 98, via_kPa = [1, 10, 50, 200] },',
        '{ stage = "compress", p_kPa = [1, 10], stage_duration_s = 0.002 },\n'
        '    { stage = "compress", p_kPa = 20, stage_duration_s = "equilibrium" },\n'
        '    { stage = "compress", p_kPa = 30 },\n    { stage = "wet", stage_duration_s = 0.003 },')
    (t,) = parse_programme(text, "t.toml").tests
    assert t.attrs["stage_duration"] == 0.01      # the cell's default for this test
    assert [s.kwargs.get("duration") for s in t.stages] == [None, 0.002, 0.002, "equilibrium", None, 0.003]
    at_test = text.replace('figures = "6a"', 'figures = "6a"\nstage_duration_s = "equilibrium"')
    (t,) = parse_programme(at_test, "t.toml").tests
    assert t.attrs["stage_duration"] == "equilibrium"


@pytest.mark.parametrize("value, words", [("0", "(0, 60] s"), ("-1.0", "(0, 60] s"), ('"forever"', "equilibrium"),
                                          ("true", "a boolean is not a number"), ("61", "(0, 60] s")])
def test_bad_stage_duration_is_named(tmp_path, value, words):
    msg = bad(with_stage(f'{{ stage = "compress", p_kPa = 10, stage_duration_s = {value} }}'), tmp_path)
    assert "test[0].stages[2].stage_duration_s" in msg and words in msg
    msg = bad(GOOD.replace('name = "t"', f'name = "t"\nstage_duration_s = {value}'), tmp_path)
    assert "programme.stage_duration_s" in msg
    msg = bad(with_stage('{ stage = "shear", path = "constant_p", axial_strain = 0.1, stage_duration_s = 1.0 }'),
              tmp_path)
    assert "stage_duration_s" in msg and "unknown key" in msg


def test_replicates_run_on_consecutive_seeds_with_derived_ids(tmp_path):
    text = GOOD.replace('name = "t"', 'name = "t"\nreplicates = 3')
    tests = parse_programme(text, "t.toml").tests
    assert [(t.test_id, t.seed, t.attrs["replicate"], t.attrs["replicate_of"]) for t in tests] == \
        [("iso_r0", 3, 0, "iso"), ("iso_r1", 4, 1, "iso"), ("iso_r2", 5, 2, "iso")]
    assert all(t.attrs["replicates"] == 3 for t in tests)
    one = text.replace('figures = "6a"', 'figures = "6a"\nreplicates = 1')
    assert [t.test_id for t in parse_programme(one, "t.toml").tests] == ["iso"]
    assert "must be an integer in [1, 1000]" in bad(text.replace("replicates = 3", "replicates = 0"), tmp_path)
    clash = text + GOOD[GOOD.index("[[test]]"):].replace('id = "iso"', 'id = "iso_r1"\nreplicates = 1')
    assert "duplicate test id" in bad(clash, tmp_path)


def test_specimen_preparation_and_constant_rate_compress_reach_the_cell(tmp_path):
    """[specimen] preparation keys reach Specimen.paper's arguments; a compress stage's inertial_number
    reaches every cell stage it gives; a compaction key without a compaction is refused."""
    from dem_lab.paths.runner import specimen_recipe

    text = GOOD.replace("seed = 3", 'seed = 3\npreparation = "friction"\ncompaction_friction_deg = 30').replace(
        '{ stage = "compress", p_kPa = 98, via_kPa = [1, 10, 50, 200] },',
        '{ stage = "compress", p_kPa = [1, 10], inertial_number = 0.002 },\n    { stage = "compress", p_kPa = 20 },')
    prog = parse_programme(text, "t.toml")
    assert specimen_recipe(prog.specimen, 7) == {"n": 80, "seed": 7, "e0": 0.262, "boundary": "walls",
                                                 "preparation": "friction", "compaction_friction_deg": 30}
    (t,) = prog.tests
    assert [s.kwargs for s in t.stages[1:]] == [{"p": 1, "inertial_number": 0.002}, {"p": 10, "inertial_number": 0.002},
                                               {"p": 20}]
    assert "preparation" not in parse_programme(GOOD, "good.toml").specimen
    msg = bad(GOOD.replace("seed = 3", "seed = 3\ncompaction_P_s_N = 5"), tmp_path)
    assert "compaction_P_s_N" in msg and "friction" in msg
    msg = bad(GOOD.replace("seed = 3", 'seed = 3\npreparation = "soggy"'), tmp_path)
    assert "soggy" in msg and "moist" in msg
