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


# ----------------------------------------------------------------------------- cell API
@pytest.fixture(scope="module")
def specimens():
    from dem_lab.specimen import Specimen
    return {seed: Specimen.generate(n=100, seed=seed) for seed in range(4)}


def test_wet_refuses_increments_and_a_rate_together(specimens):
    from dem_lab.cell import TriaxialCell
    cell = TriaxialCell(specimens[0], progress=False)
    cell.set_adhesion(5.0)
    n = cell.results.sizes["record"]
    with pytest.raises(bounds.InputError, match=r"wet\(increments = 2, rate = 1.0\): give either increments or a "
                                                r"rate, not both"):
        cell.wet(increments=2, rate=1.0)
    assert cell.results.sizes["record"] == n and cell.stage_index == 0


def _held(specimen, duration):
    """compress(p=10) then hold(stress_ratio=100) on 100 discs with P_s = 5 N: its closing record, the
    servo's reading (kPa) at its end and the target."""
    from dem_lab.cell import Fidelity, TriaxialCell
    cell = TriaxialCell(specimen, fidelity=Fidelity.quick(), progress=False, stage_duration=duration)
    cell.set_adhesion(5.0)
    cell.compress(p=10)
    cell.hold(stress_ratio=100)
    return cell.results.isel(record=-1), cell.measure.servo_stresses(), cell.target, cell.fidelity.stress_tol


def test_a_held_stage_never_claims_a_target_it_did_not_reach(specimens):
    """The hold at ratio 100 reaches its target, then a weak specimen lets the lateral stress fall:
    seed 1 under 1 ms control ends 14 % below its sigma3 target. Every stage ends ``duration`` only at
    its target, else ``duration_off_target``."""
    from dem_lab.cell.equilibrium import stresses_at_target
    seen = set()
    for seed, spec in specimens.items():
        rec, (s1, s3), target, tol = _held(spec, 1e-3)
        reason = str(rec.end_reason.values)
        assert reason == ("duration" if stresses_at_target(s1, s3, target, tol) else "duration_off_target"), seed
        seen.add(reason)
        if seed == 1:
            assert reason == "duration_off_target" and s3 < (1 - tol) * target["sigma3"], (s3, target)
    assert seen == {"duration", "duration_off_target"}


# ----------------------------------------------------------------------------- files and signals
TWO_TESTS = """
[specimen]
n = 80
[[test]]
id = "a"
figures = "6a"
stages = [{ stage = "compress", p_kPa = 5 }]
[[test]]
id = "b"
figures = "6a"
stages = [{ stage = "compress", p_kPa = 5 }]
"""


def test_a_worker_that_dies_after_writing_its_result_leaves_the_test_done(tmp_path):
    """A worker's SIGTERM after its result file was written used to mark that test pending. Here the
    pool is a stand-in: test a's worker writes a.nc (and its checkpoint is still there) and dies; b is
    still running, with a stale b.nc from before it started. a is done (its checkpoint removed), b
    pending, and the run stops with WorkersLost."""
    import concurrent.futures as cf
    import os
    from concurrent.futures.process import BrokenProcessPool

    from dem_lab.paths.manifest import Manifest
    from dem_lab.paths.runner import CHECKPOINTS, WorkersLost, _schedule

    prog = parse_programme(TWO_TESTS, "two.toml")
    out = tmp_path / "run"
    manifest = Manifest.create(out, prog)
    (out / "b.nc").write_bytes(b"stale")
    os.utime(out / "b.nc", (1e9, 1e9))
    futures = {}

    def submit(task):
        fut = futures[task["test_id"]] = cf.Future()
        if task["test_id"] == "a":
            (out / CHECKPOINTS).mkdir(parents=True, exist_ok=True)
            (out / CHECKPOINTS / "a.nc").write_bytes(b"checkpoint")
            (out / "a.nc").write_bytes(b"result")
            fut.set_exception(BrokenProcessPool("a worker was terminated"))
        return fut
    with pytest.raises(WorkersLost, match="while running a"):
        _schedule(manifest, prog, list(prog.tests), None, 2, submit, lambda: None, None, lambda: None)
    again = Manifest.load(out)
    assert again.tests["a"]["status"] == "done" and again.tests["a"]["stages_done"] == 1
    assert "result file written" in again.tests["a"]["note"]
    assert again.tests["b"]["status"] == "pending" and "interrupted" in again.tests["b"]["note"]
    assert not (out / CHECKPOINTS / "a.nc").exists()
