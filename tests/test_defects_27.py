"""Places where the input contract broke (programmes, CLI, kernel benchmark, cell API, env, files):
each test reproduces one and checks the documented refusal or the correct behaviour (docs/limits.md)."""

from __future__ import annotations

import pytest
from dem_lab.paths import ProgrammeError, parse_programme

from dem_lab import bounds

PROG = """
[scale.quick.specimen]
n = 80
[[test]]
id = "{id}"
figures = "8"
{extra}
stages = [
    {{ stage = "set_adhesion", P_s_N = 5 }},
    {{ stage = "compress", p_kPa = 98 }},
    {stages}
]
"""


def programme(id="t", extra="", stages=""):
    return PROG.format(id=id, extra=extra, stages=stages)


def refused(text: str) -> str:
    with pytest.raises(ProgrammeError) as err:
        parse_programme(text, "p.toml")
    return str(err.value)


# ----------------------------------------------------------------------------- programmes
def test_stated_path_must_agree_with_isotropic_stages():
    msg = refused(programme(extra='path = "constant_p"'))
    assert "p.toml: test[0].path = 'constant_p': the stages give isotropic" in msg
    assert parse_programme(programme(extra='path = "isotropic"'), "p.toml").tests[0].attrs["path"] == "isotropic"


def test_stated_path_must_be_a_path_of_the_stages():
    hold = '{ stage = "hold", stress_ratio = 1.5, path = "constant_sigma3" },'
    msg = refused(programme(extra='path = "constant_p"', stages=hold))
    assert "test[0].path = 'constant_p': the stages give constant_sigma3" in msg
    msg = refused(programme(extra='path = "isotropic"', stages=hold))
    assert "test[0].path = 'isotropic': the stages give constant_sigma3" in msg
    both = hold + '{ stage = "shear", path = "constant_p", axial_strain = 0.01 },'
    assert "state the test's path" in refused(programme(stages=both))
    prog = parse_programme(programme(extra='path = "constant_p"', stages=both), "p.toml")
    assert prog.tests[0].attrs["path"] == "constant_p"


def test_test_id_longer_than_a_file_name_is_refused_with_the_limit():
    limit = bounds.TEST_ID_CHARS.hi
    assert parse_programme(programme(id="a" * limit), "p.toml").tests[0].test_id == "a" * limit
    msg = refused(programme(id="a" * 300))
    assert "test[0].id = 'aaaa" in msg and "300 characters" in msg and f"[1, {limit}] characters" in msg
    # replicates lengthen the id: the limit is on the id that names the file
    msg = refused(programme(id="a" * limit, extra="replicates = 2"))
    assert f"'{'a' * limit}_r0'" in msg and f"{limit + 3} characters" in msg


@pytest.mark.parametrize("tid", ["a/b", "a b", "..", "-x", "a\\\\b", "é"])
def test_test_id_with_characters_a_file_name_cannot_hold_is_refused(tid):
    msg = refused(programme(id=tid))
    assert "test[0].id = " in msg and "letters, digits and _ . + - only" in msg
    assert f"at most {bounds.TEST_ID_CHARS.hi} characters" in msg


# ----------------------------------------------------------------------------- dem-lab bench kernel
@pytest.mark.parametrize("argv, words", [
    (["--repeat", "0"], "repeat = 0: must be an integer in [1, 1000]"),
    (["--p-s", "nan"], "p_s = nan N: must be a number in [0, 10000] N (not nan)"),
    (["--steps", "-5"], "steps = -5: must be an integer in [1, 1000000000]"),
    (["--steps", "0"], "steps = 0: must be an integer in [1, 1000000000]"),
    (["--threads", "0"], "threads = 0: must be an integer in [1, "),
    (["--stress", "-1"], "stress = -1.0 Pa: must be a number in (0, 1e+08] Pa"),
    (["--n", "2"], "n = 2 discs: must be an integer in [80, "),
])
def test_bench_kernel_refuses_bad_arguments_before_running(argv, words, capsys, monkeypatch):
    from dem_lab.bench import kernel
    from dem_lab.cli import main as cli

    monkeypatch.setattr(kernel, "first_call_seconds", lambda: pytest.fail("the benchmark started"))
    assert cli(["bench", "kernel", *argv]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"dem-lab bench: {words}"), err
