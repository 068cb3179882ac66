"""Every command ``dem-lab --help`` lists has a smoke test on tiny inputs that checks what it writes.

:data:`SMOKE` maps each command (found by walking the argparse parser of ``dem_lab.cli``, sub-subcommands
included) to the test that runs it; ``test_every_command_has_a_smoke_test`` fails when a command is added
without one, or when a registered test is gone or no longer runs its command. The bench commands' tests
are here; the others are registered against the tests that already run them.
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import os
import statistics
import sys
from dataclasses import replace
from pathlib import Path

import numba
import pytest
from conftest import MACHINE_KEYS, ROOT

from dem_lab.bench import speed_error
from dem_lab.cell import Fidelity
from dem_lab.cli import build_parser
from dem_lab.cli import main as cli

#: command words -> "file::test" that runs the command and checks the shape of its output
SMOKE = {
    ("specimen",): "tests/test_cli_errors.py::test_specimen_command_makes_a_periodic_specimen",
    ("bench", "kernel"): "tests/test_commands.py::test_bench_kernel",
    ("bench", "batch"): "tests/test_commands.py::test_bench_batch",
    ("bench", "speed-error"): "tests/test_commands.py::test_bench_speed_error",
    ("bench", "env"): "tests/test_commands.py::test_bench_env",
    ("run",): "tests/test_paths_run.py::test_result_files_manifest_and_report",
    ("resume",): "tests/test_paths_run.py::test_keyboard_interrupt_inside_a_stage_then_resume_is_identical",
    ("report",): "tests/test_cli_errors.py::test_report_of_a_good_directory_exits_0",
    ("export",): "tests/test_run_files.py::test_export_vtk_read_back_with_meshio",
    ("replay",): "tests/test_replay.py::test_replayed_records_follow_the_csv",
    ("calibrate",): "tests/test_calibrate.py::test_killed_calibration_resumes_to_the_same_posterior",
}


def commands(parser: argparse.ArgumentParser, prefix: tuple = ()) -> list[tuple]:
    """The leaf commands of ``parser``, as tuples of words, through every level of subparsers."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return [prefix] if prefix else []
    return [c for a in subs for name, p in a.choices.items() for c in commands(p, (*prefix, name))]


def test_every_command_has_a_smoke_test():
    found = commands(build_parser())
    assert ("bench", "speed-error") in found and ("specimen",) in found    # the walk reaches both levels
    missing = [" ".join(c) for c in found if c not in SMOKE]
    assert not missing, f"commands without a smoke test in tests/test_commands.py SMOKE: {missing}"
    stale = [" ".join(c) for c in SMOKE if c not in found]
    assert not stale, f"SMOKE names commands dem-lab no longer has: {stale}"
    for words, where in SMOKE.items():
        file, name = where.split("::")
        tree = ast.parse((ROOT / file).read_text())
        fn = next((f for f in tree.body if isinstance(f, ast.FunctionDef) and f.name == name), None)
        assert fn is not None, f"{' '.join(words)}: {where} does not exist"
        called = {c.value for c in ast.walk(fn) if isinstance(c, ast.Constant) and isinstance(c.value, str)}
        fixtures = {a.arg for a in fn.args.args}
        # the test (or, for an existing test, the module fixture it takes) passes the command's words
        assert set(words) <= called | fixture_strings(tree, fixtures), f"{where} does not run {' '.join(words)}"


def test_the_walk_finds_every_level_of_subcommands():
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    sub.add_parser("a").add_subparsers().add_parser("b")
    sub.add_parser("c")
    assert commands(parser) == [("a", "b"), ("c",)]


def fixture_strings(tree: ast.Module, names: set) -> set:
    """String constants of the module-level functions ``names`` (the fixtures a test takes)."""
    return {c.value for f in tree.body if isinstance(f, ast.FunctionDef) and f.name in names
            for c in ast.walk(f) if isinstance(c, ast.Constant) and isinstance(c.value, str)}


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    """A private specimen library; the kernel's 80-disc reference scene is prepared once and cached there."""
    d = tmp_path_factory.mktemp("bench") / "specimens"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DEM_LAB_SPECIMENS", str(d))
        yield d


def json_out(capsys) -> dict:
    return json.loads(capsys.readouterr().out)


def test_bench_kernel(library, capsys):
    assert cli(["bench", "kernel", "--n", "80", "--steps", "40", "--repeat", "2", "--json"]) == 0
    out = json_out(capsys)
    assert out["benchmark"] == "kernel" and MACHINE_KEYS <= set(out)
    assert (out["particles"], out["steps"], len(out["repeats_seconds"])) == (80, 40, 2)
    assert out["seconds"] == statistics.median(out["repeats_seconds"])
    assert out["particle_steps_per_s"] == pytest.approx(80 * 40 / out["seconds"])
    assert out["coordination"] == pytest.approx(2 * out["contacts"] / 80) and out["contacts"] > 0
    assert out["kernel_threading_layer"] == "serial" and out["threads"] == 1
    assert not out["chooser_runs_parallel"] and out["chooser_probes"] == []
    assert list(library.glob("bench-kernel-v2_n80_seed0_*.npz"))        # the prepared scene is cached


def _load_children() -> list[str]:
    """Command lines of this process's children that are the benchmark's CPU-bound load."""
    pid = os.getpid()
    kids = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    lines = [Path(f"/proc/{k}/cmdline").read_bytes().decode(errors="replace") for k in kids
             if Path(f"/proc/{k}/cmdline").exists()]
    return [c for c in lines if "while True" in c]


def test_bench_kernel_vs_one_with_load(library, capsys):
    threads = min(2, numba.config.NUMBA_NUM_THREADS)
    assert cli(["bench", "kernel", "--n", "80", "--steps", "40", "--repeat", "3", "--threads", str(threads),
                "--vs-one", "--load", "1", "--json"]) == 0
    out = json_out(capsys)
    assert out["benchmark"] == "kernel-vs-one" and MACHINE_KEYS <= set(out)
    assert (out["load_processes"], out["threads"], out["adapt_threads"]) == (1, threads, True)
    one, many = out["repeats_seconds"]["one"], out["repeats_seconds"]["many"]
    assert len(one) == len(many) == 3
    assert out["threads_vs_one"] == pytest.approx(statistics.median(one) / statistics.median(many))
    assert out["threads_vs_one_total_time"] == pytest.approx(sum(one) / sum(many))
    assert len(out["load_average_before"]) == 3 and not _load_children()   # the load is stopped


def test_bench_env(library, capsys):
    small = ["--steps", "4", "--vector-steps", "2", "--num-envs", "2", "--n", "40", "--json"]
    assert cli(["bench", "env", *small, "--policy", "random"]) == 0
    out = json_out(capsys)
    assert out["benchmark"] == "env" and MACHINE_KEYS <= set(out)
    assert out["env_kwargs"] == {"task": "min_collapse", "n": 40} and out["num_envs"] == 2
    single, vector = out["single"], out["vector"]
    assert out["single_env_steps_per_s"] == single["env_steps_per_s"] > 0
    assert out["vector_env_steps_per_s"] == vector["env_steps_per_s"] > 0
    assert single["dem_steps_per_env_step"] > 0 and vector["dem_steps_per_env_step"] > 0
    assert vector["type"] == "WettingPathVectorEnv"
    # before/after: this interpreter against itself, in subprocesses taking turns
    assert cli(["bench", "env", *small, "--against", sys.executable, "--turns", "1"]) == 0
    out = json_out(capsys)
    med = out["median_env_steps_per_s"]
    assert len(out["runs"]["this"]) == len(out["runs"]["against"]) == 1
    for kind in ("single", "vector"):
        assert out["ratio"][kind] == pytest.approx(med["this"][kind] / med["against"][kind])
        assert med["against"][kind] == out["runs"]["against"][0][kind]["env_steps_per_s"]
    assert out["single_env_steps_per_s"] == med["this"]["single"]


def test_bench_batch(library, capsys):
    assert cli(["bench", "batch", "--n", "80", "--steps", "40", "--repeat", "1", "--threads", "2",
                "--specimens", "2", "--batch-n", "80", "--batch-steps", "40", "--json"]) == 0
    out = json_out(capsys)
    assert out["benchmark"] == "batch" and MACHINE_KEYS <= set(out)
    th, ba = out["threads"], out["batch"]
    assert (th["particles"], th["steps"], th["repeat"]) == (80, 40, 1)
    variants = {"serial", "parallel_1", "parallel_2", "shuffled_serial", "shuffled_parallel_2"}
    assert set(th["particle_steps_per_s"]) == variants
    for k in ("speedup_2_over_1", "speedup_2_over_serial", "compute_loop_2_over_1", "memory_loop_2_over_1"):
        assert math.isfinite(th[k]) and th[k] > 0, k
    assert (ba["specimens"], ba["particles_each"], ba["steps"]) == (2, 80, 40)
    assert ba["bit_identical"] is True and set(ba["particle_steps_per_s"]) == {"sequential", "batched"}


def test_bench_speed_error(tmp_path, monkeypatch, capsys):
    """One knob with one setting on an 80-disc specimen, against a cheap reference (the real one, the
    finest settings, takes minutes): the rows carry time and error, the files named are written."""
    ref = replace(Fidelity.quick(), record_interval=200)
    monkeypatch.setattr(speed_error, "REFERENCE", ref)
    monkeypatch.setattr(speed_error, "KNOBS", {"dt": [("dt_fraction=0.2", {"dt_fraction": 0.2})]})
    monkeypatch.setattr(speed_error, "LEVELS_A", (2.0, 10.0))
    monkeypatch.setattr(speed_error, "STRAIN_B", 0.01)
    out = tmp_path / "se"
    assert cli(["bench", "speed-error", "--knobs", "dt", "--n", "80", "--out", str(out), "--json"]) == 0
    result = json_out(capsys)
    assert result == json.loads((out / "speed_error.json").read_text())
    assert (result["benchmark"], result["n"], result["protocol"]) == ("speed-error", 80, speed_error.PROTOCOL)
    assert MACHINE_KEYS <= set(result["machine"]) and len(result["machine"]["load_average_end"]) == 3
    reference, row = result["rows"]
    assert (reference["knob"], row["knob"], row["setting"]) == ("reference", "dt", "dt_fraction=0.2")
    for r in (reference, row):
        assert r["status"] == "ok" and r["seconds"] > 0 and r["cpu_seconds"] > 0 and r["steps"] > 0
        assert r["steps"] == r["steps_A"] + r["steps_B"] and len(r["e_curve"]) == 2
        assert {"err_e", "err_de", "err_peak"} <= set(r)
    assert reference["err_e"] == reference["err_de"] == reference["err_peak"] == 0.0
    assert row["err_de"] == pytest.approx(abs(row["de"] - reference["de"]))
    assert row["fidelity"]["dt_fraction"] == 0.2 and row["ref_cpu_seconds"] == reference["cpu_seconds"]
    md = (out / "speed_error.md").read_text()
    assert md.startswith("| knob | setting |") and "| dt | dt_fraction=0.2 | 80 |" in md
    assert f"load average {result['machine']['load_average'][0]:.2f} at start" in md
    assert (out / "speed_error.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
