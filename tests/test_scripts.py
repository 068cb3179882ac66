"""Every script in benchmarks/ and examples/ runs in its small mode and writes what its docstring says.

:data:`SMOKE` maps each script to its test; ``test_every_script_has_a_smoke_test`` fails when a script is
added without one. Each script is imported from its file and its ``main(argv)`` called in this process
(the kernels are compiled once per session), on the smallest inputs that exercise every part of it:
walled specimens of 80 discs (the smallest that generates), periodic cells of 40, few steps, the quick
fidelity. Scripts that read result files run on :func:`conftest.tiny_study_run`.
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import MACHINE_KEYS, ROOT

#: script -> its smoke test in this file
SMOKE = {
    "benchmarks/calibration_diagnostic.py": "test_calibration_study_and_diagnostic",
    "benchmarks/calibration_study.py": "test_calibration_study_and_diagnostic",
    "benchmarks/cell_compress_wet.py": "test_cell_compress_wet",
    "benchmarks/cell_threads.py": "test_cell_threads",
    "benchmarks/contact_definitions.py": "test_contact_definitions",
    "benchmarks/duration_fidelity.py": "test_duration_fidelity",
    "benchmarks/env_baselines.py": "test_env_baselines",
    "benchmarks/env_seed_collapse.py": "test_env_seed_collapse",
    "benchmarks/env_step_fidelity.py": "test_env_step_fidelity",
    "benchmarks/lammps_compare.py": "test_lammps_compare_without_lammps",
    "benchmarks/protocol_map.py": "test_protocol_map",
    "benchmarks/protocol_study.py": "test_protocol_study",
    "benchmarks/representativeness.py": "test_representativeness",
    "benchmarks/sb3_throughput.py": "test_sb3_throughput",
    "benchmarks/walls_after_periodic.py": "test_walls_after_periodic",
    "examples/train_ppo.py": "test_train_ppo",
}


def test_every_script_has_a_smoke_test():
    scripts = sorted(str(p.relative_to(ROOT)) for d in ("benchmarks", "examples") for p in (ROOT / d).glob("*.py"))
    assert scripts, "no scripts found"
    missing = [s for s in scripts if s not in SMOKE]
    assert not missing, f"scripts without a smoke test in tests/test_scripts.py SMOKE: {missing}"
    assert sorted(SMOKE) == scripts, f"SMOKE names scripts that are gone: {sorted(set(SMOKE) - set(scripts))}"
    for name in SMOKE.values():
        assert callable(globals().get(name)), name


def script(path: str):
    """The script at ``path`` (relative to the repository) imported as a module."""
    spec = importlib.util.spec_from_file_location("script_" + Path(path).stem, ROOT / path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def library(tmp_path, monkeypatch):
    monkeypatch.setenv("DEM_LAB_SPECIMENS", str(tmp_path / "specimens"))


def finite(*values) -> bool:
    return all(isinstance(v, int | float) and math.isfinite(v) for v in values)


def test_cell_compress_wet(tmp_path, library):
    out = tmp_path / "cell.json"
    script("benchmarks/cell_compress_wet.py").main(["--n", "80", "--presets", "quick", "--out", str(out)])
    res = json.loads(out.read_text())
    assert MACHINE_KEYS <= set(res["machine"])
    (row,) = res["rows"]
    assert (row["preset"], row["n"]) == ("quick", 80)
    assert row["compress_steps"] > 0 and row["wet_steps"] > 0
    assert row["collapse_de"] == pytest.approx(row["e_after_compress"] - row["e_after_wet"])


def test_cell_threads(tmp_path, library):
    out = tmp_path / "threads.json"
    script("benchmarks/cell_threads.py").main(["--n", "80", "--repeat", "1", "--p", "5", "--out", str(out)])
    res = json.loads(out.read_text())
    assert MACHINE_KEYS <= set(res["machine"]) and res["discs"] == 80
    assert set(res["runs"]) == {"serial", "parallel_1", "parallel_2"}
    # the serial and the parallel kernels give the same result (tests/test_parallel.py): same steps, same e
    assert len({(r[0]["steps"], r[0]["e_final"]) for r in res["runs"].values()}) == 1
    assert finite(res["speedup_2_over_serial"], res["speedup_2_over_1"])


def test_contact_definitions(tiny_study_run, tmp_path, capsys):
    md = tmp_path / "contacts.md"
    script("benchmarks/contact_definitions.py").main([str(tiny_study_run), "--md", str(md)])
    text = md.read_text()
    assert text.strip() in capsys.readouterr().out
    # one table: the two replicates of the wetting test (figures 11), every definition a row
    assert text.count("#### duration 0.001 s, P_s = 20 N released at p = 100 kPa") == 1
    assert "(2 specimens)" in text
    for d in ("geometric", "compressive", "mechanical", "near", "capillary"):
        assert f"| {d} | " in text


def test_duration_fidelity(tmp_path, library):
    out = tmp_path / "duration.json"
    script("benchmarks/duration_fidelity.py").main(["--n", "80", "--duration", "0.0001", "--seeds", "0",
                                                    "--out", str(out)])
    res = json.loads(out.read_text())
    assert MACHINE_KEYS <= set(res["machine"]) and (res["n"], res["duration_s"]) == (80, 0.0001)
    assert [r["variant"] for r in res["rows"]] == ["quick", "paper", "noise"]
    paper = res["rows"][1]
    for r in res["rows"]:
        assert len(r["e_saturated"]) == 7 and finite(r["de_20N_100kPa"], r["cpu_seconds"])
    quick = res["rows"][0]
    assert res["summary"]["quick"]["max_abs_de"] == pytest.approx(abs(quick["de_20N_100kPa"] - paper["de_20N_100kPa"]))
    assert set(res["cpu_seconds"]) == {"quick", "paper", "noise"}


def test_env_baselines(tmp_path, library):
    pytest.importorskip("cma")
    out = tmp_path / "baselines.json"
    doc = script("benchmarks/env_baselines.py").main(["--n", "40", "--train-seeds", "0", "--eval-seeds", "8,9",
                                                       "--generations", "1", "--popsize", "2", "--json", str(out)])
    res = json.loads(out.read_text())
    assert MACHINE_KEYS <= set(res) and res["eval_seeds"] == [8, 9] and res["train_seeds"] == [0]
    assert list(res["results"]) == ["random", "scripted load_first", "scripted wet_first",
                                    "scripted surcharge_first", "CMA-ES path"]
    assert res["cma_es"]["evaluations"] == 2 and len(res["cma_es"]["waypoint"]) == 3
    for name, r in doc["results"].items():
        assert [e["specimen_seed"] for e in r["episodes"]] == [8, 9], name
        assert r["return"]["mean"] == pytest.approx(np.mean([e["return"] for e in r["episodes"]]))


def test_env_seed_collapse(tmp_path, library):
    out = tmp_path / "seeds.json"
    env = ["--env", "n=40", "--env", "max_dem_steps=2000", "--env", "reset_max_dem_steps=20000"]
    script("benchmarks/env_seed_collapse.py").main(["--seeds", "0,1", *env, "--json", str(out)])
    res = json.loads(out.read_text())
    assert MACHINE_KEYS <= set(res) and res["order"] == "load_first"
    assert res["env"] == {"n": "40", "max_dem_steps": "2000", "reset_max_dem_steps": "20000"}
    assert [e["seed"] for e in res["episodes"]] == [0, 1]
    for e in res["episodes"]:
        assert e["env_steps"] > 0 and e["dem_steps"] > 0 and finite(e["collapse_strain"]) and e["end"]


def test_lammps_compare_without_lammps(tmp_path, library, monkeypatch, capsys):
    """CI has no LAMMPS: our side is timed and the LAMMPS inputs written, and the JSON says LAMMPS did not run."""
    mod = script("benchmarks/lammps_compare.py")
    monkeypatch.setattr(mod, "lammps_executable", lambda: None)
    out, keep = tmp_path / "lammps.json", tmp_path / "inputs"
    assert mod.main(["--n", "80", "--steps", "50", "--repeat", "1", "--out", str(out), "--keep", str(keep)]) == 0
    assert "LAMMPS not run" in capsys.readouterr().out
    res = json.loads(out.read_text())
    assert res["lammps"] is None and "no lmp / lmp_serial on PATH" in res["lammps_note"]
    assert MACHINE_KEYS <= set(res) and (res["particles"], res["steps"]) == (80, 50)
    assert res["ours_particle_steps_per_s"] == pytest.approx(80 * 50 / res["ours_seconds"][0])
    assert "ratio_ours_over_lammps" not in res
    for style in ("hooke-history", "granular"):
        assert res[style]["mapping"]["style"] == style
        data = (keep / style / "data.discs").read_text()
        assert "80 atoms" in data and len(data.split("Velocities")[1].strip().splitlines()) == 80
        assert "run 50" in (keep / style / "in.discs").read_text()


def test_protocol_study(tiny_study_run, tmp_path):
    md, js = tmp_path / "study.md", tmp_path / "study.json"
    script("benchmarks/protocol_study.py").main([str(tiny_study_run), "--md", str(md), "--json", str(js)])
    data = json.loads(js.read_text())
    assert data["controls"] == ["duration 0.001 s"]
    ctl = data["per_control"]["duration 0.001 s"]
    assert (ctl["tests"], ctl["specimens"]) == (4, 2) and ctl["test_seconds"] > 0
    assert set(ctl["curves"]) == {"5"} and set(ctl["curves"]["5"]) == {"1", "2", "5"}
    assert len(ctl["collapses"]["20"]["100"]) == 2 and ctl["claims"]
    text = md.read_text()
    assert "### Control: duration 0.001 s (4 tests, 2 specimens" in text and "### Claims x control" in text


def test_representativeness(tiny_study_run, tmp_path, capsys):
    mod = script("benchmarks/representativeness.py")
    out = tmp_path / "rep"
    mod.main(["run", "--boundary", "periodic", "--n", "100", "--seeds", "2", "--out", str(out), "--dry-run"])
    assert capsys.readouterr().out.split()[:3] == ["dem-lab", "run", str(out / "programme.toml")]
    from dem_lab.paths import load_programme

    prog = load_programme(out / "programme.toml")
    assert prog.name == "representativeness_periodic_100" and prog.specimen["n"] == 100
    assert prog.specimen["boundary"] == "periodic" and not (out / "manifest.json").exists()
    assert {t.test_id for t in prog.tests} == {f"{t}_r{k}" for t in ("wet_Ps20_p100", "shear_p196_Ps0",
                                                                    "shear_p196_Ps5") for k in (0, 1)}
    # table: the tiny run's wetting test has this study's id, control and measurement
    md, js = tmp_path / "rep.md", tmp_path / "rep.json"
    mod.main(["table", str(tiny_study_run), "--md", str(md), "--json", str(js)])
    data = json.loads(js.read_text())
    row = data["rows"]["walls_80"]["de_wet_Ps20_p100"]
    assert row["n"] == 2 and row["seeds"] == [0, 1] and finite(row["mean"], row["sd"])
    assert data["reference"] == ["walls", 80] and "Reference: walls 80 discs." in md.read_text()


def test_sb3_throughput(tmp_path, library):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "sb3.json"
    script("benchmarks/sb3_throughput.py").main(["--n-envs", "2", "--n-steps", "4", "--rollouts", "1",
                                                 "--rounds", "1", "--n", "40", "--json", str(out)])
    res = json.loads(out.read_text())
    assert MACHINE_KEYS <= set(res["meta"]) and res["meta"]["args"]["n_envs"] == 2
    assert [r["variant"] for r in res["rows"]] == ["native", "dummy"]
    for r in res["rows"]:
        assert r["env_steps"] == 8 and finite(r["rollout_steps_per_s"], r["learn_steps_per_s"])
    assert len(res["ratio_per_round"]) == 1


def test_walls_after_periodic(tmp_path):
    """Against the current core as the 'before' copy (same files: the Numba cache serves both): the
    two variants step the same state bit for bit."""
    out = tmp_path / "walls.json"
    script("benchmarks/walls_after_periodic.py").main(["--before", str(ROOT / "dem_lab" / "core"), "--n", "80",
                                                       "--rounds", "2", "--calls", "2", "--json", str(out)])
    res = json.loads(out.read_text())
    assert MACHINE_KEYS <= set(res)
    (r,) = res["results"]
    assert (r["n"], r["rounds"], r["calls_per_round"]) == (80, 2, 2) and r["bit_identical"] is True
    assert finite(r["after_over_before"], r["us_per_call_after"])


def test_env_step_fidelity(tmp_path, library):
    """A variant that restates FAST's own tolerance plays the reference's episodes to the bit (difference 0);
    one that changes it is paired with the reference seed by seed."""
    out = tmp_path / "fid.json"
    script("benchmarks/env_step_fidelity.py").main(["--seeds", "0-1", "--orders", "load_first", "--n", "40",
                                                    "--variant", "fast:", "--variant", "same:stress_tol=0.05",
                                                    "--variant", "loose:unbalanced_tol=0.05", "--json", str(out)])
    res = json.loads(out.read_text())
    assert MACHINE_KEYS <= set(res) and res["variants"]["loose"] == {"unbalanced_tol": 0.05}
    ref, same, loose = (res["results"][f"load_first/{v}"] for v in ("fast", "same", "loose"))
    assert "collapse_minus_ref" not in ref
    assert same["collapse_minus_ref"]["mean"] == 0.0 and same["return_minus_ref"]["mean"] == 0.0
    assert [e["dem_steps"] for e in same["episodes"]] == [e["dem_steps"] for e in ref["episodes"]]
    assert [e["dem_steps"] for e in loose["episodes"]] != [e["dem_steps"] for e in ref["episodes"]]  # it applied
    pairs = zip(ref["episodes"], loose["episodes"], strict=True)
    diff = [b["collapse_strain"] - a["collapse_strain"] for a, b in pairs]
    assert loose["collapse_minus_ref"]["mean"] == pytest.approx(np.mean(diff), abs=1e-15)
    assert loose["dem_steps_per_env_step"] == sum(e["dem_steps"] for e in loose["episodes"]) / loose["env_steps"]


@pytest.mark.parametrize("variant, named", [("fast", "NAME:KEY=VALUE"), ("a:stress_tol", "'stress_tol' must be KEY"),
                                            ("a:stress_tol=x", "'stress_tol=x'"), ("a:no_such=1", "no_such"),
                                            ("a:stress_tol=-1", "stress_tol"), ("a:max_dem_steps=0", "max_dem_steps")])
def test_env_step_fidelity_refuses_a_bad_variant_before_running_any(tmp_path, variant, named, capsys):
    out = tmp_path / "fid.json"
    with pytest.raises(SystemExit):
        script("benchmarks/env_step_fidelity.py").main(["--seeds", "0", "--n", "40", "--variant", "fast:",
                                                        "--variant", variant, "--json", str(out)])
    assert named in capsys.readouterr().err and not out.exists()


def test_train_ppo(tmp_path, library):
    pytest.importorskip("stable_baselines3")
    out, curve = tmp_path / "ppo.json", tmp_path / "ppo.png"
    script("examples/train_ppo.py").main(["--timesteps", "16", "--n-envs", "2", "--n-steps", "8",
                                          "--eval-every", "16", "--train-seeds", "0-1", "--eval-seeds", "2-3",
                                          "--n", "40", "--json", str(out), "--curve", str(curve)])
    res = json.loads(out.read_text())
    assert (res["train_seeds"], res["eval_seeds"]) == ([0, 1], [2, 3])
    assert MACHINE_KEYS <= set(res["machine"]) and {"torch", "stable_baselines3"} <= set(res["machine"])
    assert set(res["results"]) == {"random", "scripted load_first", "scripted wet_first", "scripted surcharge_first",
                                   "PPO (deterministic)"}
    assert res["cost"]["timesteps"] >= 16 and curve.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert res["cost"]["stopped_by_time_budget"] is False


def test_train_ppo_stops_at_its_time_budget(tmp_path, library):
    """A budget far below one rollout's time stops training after the first rollout, well short of --timesteps."""
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "ppo.json"
    script("examples/train_ppo.py").main(["--timesteps", "4096", "--n-envs", "2", "--n-steps", "8",
                                          "--eval-every", "0", "--train-seeds", "0-1", "--eval-seeds", "2-3",
                                          "--n", "40", "--time-budget", "1e-6", "--log-std-init", "-1",
                                          "--json", str(out)])
    cost = json.loads(out.read_text())["cost"]
    assert cost["stopped_by_time_budget"] is True
    assert 16 <= cost["timesteps"] <= 2 * 16 and cost["ppo"]["log_std_init"] == -1.0


def test_protocol_map(tmp_path, monkeypatch):
    """Four 40-disc periodic specimens loaded at a constant rate through 10, 30, 100 kPa: one raw line per
    seed, a second run adds nothing (it resumes), and the table holds the map cell's measures."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))   # as when run as a script: its sibling protocol_study
    mod = script("benchmarks/protocol_map.py")
    raw = tmp_path / "raw.jsonl"
    argv = ["run", "--control", "rate", "--n", "40", "--seeds", "0-3", "--ladder", "10", "30", "100", "--raw", str(raw)]
    mod.main(argv)
    rows = [json.loads(line) for line in raw.read_text().splitlines()]
    assert [r["seed"] for r in rows] == [0, 1, 2, 3] and {r["control"] for r in rows} == {"rate"}
    mod.main(argv)
    assert len(raw.read_text().splitlines()) == 4
    md, js = tmp_path / "map.md", tmp_path / "map.json"
    mod.main(["table", str(raw), "--md", str(md), "--json", str(js)])
    (cell,) = json.loads(js.read_text())["cells"].values()
    assert cell["seeds"] == [0, 1, 2, 3] and cell["ladder"] == [10.0, 30.0, 100.0] and cell["p_ref"] == 100.0
    de = cell["de"]
    assert len(de) == 4 and all(len(d) == 3 for d in de)
    for k, r in enumerate(rows):   # collapse = e before - e after the wetting, at each stress
        assert de[k] == pytest.approx([r["e_before"][str(p)] - r["e_after"][str(p)] for p in (10.0, 30.0, 100.0)])
    assert cell["held_out"]["n_select"] == 2 and cell["held_out"]["p_star"] in (10.0, 30.0, 100.0)
    assert "rate I=0.001" in md.read_text()
    mod.main(["run", "--control", "rate", "--n", "40", "--seeds", "0-1", "--ladder", "10", "30", "100",
              "--wet-from", "held", "--raw", str(raw)])   # a second cell: the bonded copies held at p, then wetted
    assert len(raw.read_text().splitlines()) == 6
    mod.main(["table", str(raw), "--json", str(js)])
    cells = json.loads(js.read_text())["cells"]
    assert sorted(len(c["seeds"]) for c in cells.values()) == [2, 4]
    assert any("wetted after a hold at p" in name for name in cells)


def test_held_out_peak_fixed_in_advance_is_tested_on_every_seed(monkeypatch):
    """``held_out_from(de, p_star)``: no seed spent on choosing p*; the paired differences of all 3 seeds."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    held_out_from = script("benchmarks/protocol_study.py").held_out_from
    de = {(20.0, s): {1.0: 0.03 + 0.001 * s, 100.0: 0.05, 1000.0: 0.01} for s in range(3)}
    assert held_out_from(de) == {}                           # 3 seeds: too few to split
    (row,) = held_out_from(de, 100.0).values()
    assert (row["n_select"], row["n_test"], row["p_star"]) == (0, 3, 100.0)
    assert row["low"][0] == pytest.approx(0.019) and row["high"][0] == pytest.approx(0.04)
    with pytest.raises(ValueError, match="interior"):
        held_out_from(de, 1000.0)


def test_calibration_study_and_diagnostic(tmp_path, monkeypatch, library, capsys):
    """The identifiability study on a one-test template at 80 discs and 6 DEM runs (3 points x 2
    replicates, one iteration): the SYNTHETIC file with the truth, the summary, the report; then the
    diagnostic on its directory (chi2 is the sum of the squared residuals, one per compared value)."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))   # as when run as a script: its sibling study
    study = script("benchmarks/calibration_study.py")
    template = tmp_path / "template.csv"
    template.write_text("# SYNTHETIC path template\n"
                        "test_id,stage,p [kPa],q [kPa],s [kPa],e [1],eps1 [%],eps3 [%],epsv [%]\n"
                        "I,compress,1,0,147,0.25,0,0,0\nI,wet,1,0,0,0.25,0,0,0\n", encoding="utf-8")
    out, js = tmp_path / "study", tmp_path / "study.json"
    assert study.main(["--out", str(out), "--runs", "6", "--iterations", "1", "--n", "80", "--workers", "1",
                       "--template", str(template), "--json", str(js)]) == 0
    lab = (out / "synthetic_lab.csv").read_text()
    assert lab.startswith("# SYNTHETIC") and "b = 0.01, friction = 20" in lab and "specimen seed 1000" in lab
    res = json.loads(js.read_text())
    assert res["dem_runs"] == 6 and res["points"] == 3 and set(res["truth_inside_95"]) == {"b", "friction"}
    for k, p in res["posterior"].items():
        assert p["prior"][0] <= p["ci95"][0] <= p["mean"] <= p["ci95"][1] <= p["prior"][1], k
        assert res["truth_inside_95"][k] == (p["ci95"][0] <= study.TRUTH[k] <= p["ci95"][1])
    assert (out / "calibration" / "calibration.md").exists()
    capsys.readouterr()
    diag = script("benchmarks/calibration_diagnostic.py")
    assert diag.main([str(out)]) == 0
    (d,) = json.loads(capsys.readouterr().out)
    assert d["values"] == len(d["residuals"]) == 1   # the one wetting row's volumetric strain change
    assert d["chi2_at_truth"] == pytest.approx(sum(r["r"] ** 2 for r in d["residuals"]), rel=1e-3)
