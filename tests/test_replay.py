"""``dem-lab replay``: a lab CSV becomes cell programmes that follow its rows (docs/lab_csv.md, "Replay").

The stages are checked twice: in the programme built from the CSV (every lab row is reached at the end
of one stage with the row's stress and suction), and in the records of a run (the closing record of
each anchor stage has the row's suction, stress state and, for shear rows, the lab's axial-strain
increment). A CSV the cell cannot follow exits 2 naming file, row and reason.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from dem_lab.paths import parse_programme

from dem_lab.calibration.replay import ReplayError, plan, principal, programme_text, stage_ends
from dem_lab.cli import main
from dem_lab.validation import read_dataset

ROOT = Path(__file__).resolve().parents[1]
HEADER = "test_id,stage,p [kPa],q [kPa],s [kPa],e [1],eps1 [%],eps3 [%],epsv [%]"

# one isotropic test with wetting in two steps and one constant-p shear test wetted during shear
LAB = f"""# SYNTHETIC test data - not laboratory measurements
{HEADER}
ISO,compress,20,0,147,1.35,0.0,0.0,0.0
ISO,compress,98,0,147,1.33,0.3,0.3,0.9
ISO,wet,98,0,75,1.30,0.7,0.7,2.1
ISO,wet,98,0,0,1.22,1.8,1.8,5.4
SH,compress,50,0,100,1.3,0,0,0
SH,shear,50,15,100,1.3,0.5,-0.1,0.3
SH,shear,50,20,100,1.3,1.0,-0.2,0.6
SH,wet,50,18,0,1.28,1.6,-0.3,1.0
SH,shear,50,22,0,1.27,2.0,-0.5,1.0
"""


def docs_example() -> str:
    """The SYNTHETIC example of docs/lab_csv.md, as written there."""
    text = (ROOT / "docs" / "lab_csv.md").read_text(encoding="utf-8")
    block = text.split("## Example (SYNTHETIC)", 1)[1].split("```", 2)[1]
    return block.strip() + "\n"


def write(tmp_path, text: str, name: str = "lab.csv") -> Path:
    f = tmp_path / name
    f.write_text(text, encoding="utf-8")
    return f


def anchor_stage(rt, step) -> dict:
    return rt.stages[step.anchor]


def test_programme_follows_the_rows_of_the_docs_example(tmp_path):
    (rt,) = plan(write(tmp_path, docs_example()))
    lab = rt.lab.rec
    assert rt.stages[0] == {"stage": "set_suction", "suction_kPa": 147.0}   # bond before loading
    first = rt.steps[0]
    # the first compression passes 1 .. 10 kPa and ends at the first row's 20 kPa
    assert [st["p_kPa"] for st in rt.stages[1:first.anchor + 1]] == [1, 2, 5, 10, 20]
    suction = 147.0
    for j, step in enumerate(rt.steps):
        st = anchor_stage(rt, step)
        if step.lab_stage == "compress":
            assert st == {"stage": "compress", "p_kPa": lab["p"][j]}
        else:   # wet rows: suction to the row's value at the previous row's stress
            s = rt.lab.bond[j]
            assert s < suction
            kinds = [x["stage"] for x in rt.stages[step.start + 1:step.anchor + 1]]
            if s == 0:
                assert kinds == ["wet"]
            else:
                assert kinds == ["set_suction", "compress"]
                assert rt.stages[step.anchor - 1]["suction_kPa"] == s
                assert st["p_kPa"] == lab["p"][j - 1]
            suction = s
        if j:
            assert step.start == rt.steps[j - 1].anchor
    prog = parse_programme(programme_text([rt], "lab.csv"), "replay.toml")
    assert [t.test_id for t in prog.tests] == ["W98_r0", "W98_r1", "W98_r2"]
    assert len(prog.tests[0].stages) == len(rt.stages)   # one cell stage per programme stage


def test_shear_rows_shear_by_the_lab_increment_and_wet_at_the_lab_ratio(tmp_path):
    _, sh = plan(write(tmp_path, LAB))
    assert sh.path == "constant_p"
    lab = sh.lab.rec
    for j, step in enumerate(sh.steps):
        st = anchor_stage(sh, step)
        if step.lab_stage == "shear":
            assert st["stage"] == "shear" and st["path"] == "constant_p" and st["p_kPa"] == 50.0
            assert st["axial_strain"] == pytest.approx(lab["eps1"][j] - lab["eps1"][j - 1])
            assert step.compare == ("depsv", "ratio")
        if step.lab_stage == "wet":
            held = sh.stages[step.start]   # the wet row's own ratio, held before the suction falls
            s1, s3 = principal(lab["p"][j], lab["q"][j])
            assert held == {"stage": "hold", "stress_ratio": pytest.approx(s1 / s3, rel=1e-5),
                            "path": "constant_p", "p_kPa": 50.0}
            assert st == {"stage": "wet", "increments": 1}
            assert step.compare == ("depsv", "deps1")


def test_replayed_records_follow_the_csv(tmp_path, capsys):
    """A run through the CLI (80 discs, 1 replicate): the closing record of each anchor stage has the
    row's suction, its mean stress (isotropic rows) or its stress ratio (held rows), and the lab's
    axial-strain increment over each shear row; the report and table are written."""
    lab = write(tmp_path, LAB)
    out = tmp_path / "out"
    assert main(["replay", str(lab), "--out", str(out), "--replicates", "1", "--n", "80", "--workers", "1",
                 "--no-progress"]) == 0
    for rt in plan(lab):
        ds = read_dataset(out / f"{rt.test_id}.nc")
        ends = stage_ends(ds)
        suction = ds["suction"].values[np.r_[ds["stage_index"].values[1:] != ds["stage_index"].values[:-1], True]]
        assert json.loads(ds.attrs["test_json"])["stages"] == rt.stages   # the run's own programme
        assert len(ends["p"]) == len(rt.stages)
        assert list(ends["stage"]) == [st["stage"] for st in rt.stages]
        r = rt.lab.rec
        for j, step in enumerate(rt.steps):
            assert suction[step.anchor] == pytest.approx(rt.lab.bond[j], abs=1e-9)
            st = rt.stages[step.anchor]
            if st["stage"] == "compress":
                # 80 discs held 1 ms end within a few % of the target ('duration_off_target')
                assert ends["p"][step.anchor] == pytest.approx(r["p"][j], rel=0.1)
            if st["stage"] == "shear":
                d = ends["eps1"][step.anchor] - ends["eps1"][step.start]
                assert d == pytest.approx(r["eps1"][j] - r["eps1"][j - 1], rel=0.05)
            if step.start is not None and rt.stages[step.start]["stage"] == "hold":
                held = rt.stages[step.start]["stress_ratio"]
                assert ends["stress_ratio"][step.start] == pytest.approx(held, rel=0.1)
    report = (out / "replay_report.md").read_text(encoding="utf-8")
    assert "SYNTHETIC" in report
    assert "Absolute void ratios are not compared" in report
    assert (out / "replay.png").stat().st_size > 0
    rows = (out / "replay_compare.csv").read_text().splitlines()
    # one line per compared quantity per row: ISO 3 x depsv; SH 3 shear x 2 + 1 wet x 2
    assert len(rows) == 1 + 3 + 8


BAD = {
    "a wet row that raises the suction": (
        f"{HEADER}\nA,compress,50,0,50,1,0,0,0\nA,wet,50,0,80,1,0,0,0\n", 3, "must lower the suction"),
    "a wet row that changes the net stress": (
        f"{HEADER}\nA,compress,50,0,50,1,0,0,0\nA,wet,100,0,0,1,0,0,0\n", 3, "changes the net stress"),
    "a shear row without a stress state": (
        f"{HEADER}\nA,set_suction,,0,50,1,0,0,0\nA,shear,50,10,50,1,1,0,0\n", 3, "needs a stress state first"),
    "a shear row that unloads axially": (
        f"{HEADER}\nA,compress,50,0,50,1,0.5,0,0\nA,shear,50,10,50,1,0.2,0,0\n", 3, "axial strain increment"),
    "a compress row that changes the suction": (
        f"# comment line\n{HEADER}\nA,compress,50,0,50,1,0,0,0\nB,compress,50,0,0,1,0,0,0\n"
        "A,compress,90,0,20,1,0,0,0\n", 5, "suction changes"),
    "a first row under deviator stress": (
        f"{HEADER}\nA,compress,50,30,50,1,0,0,0\n", 2, "starts isotropic"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_unreplayable_csv_is_refused_with_file_row_and_reason(tmp_path, capsys, case):
    text, row, why = BAD[case]
    f = write(tmp_path, text)
    with pytest.raises(ReplayError, match=rf"{re.escape(str(f))}: row {row}: .*{why}"):
        plan(f)
    assert main(["replay", str(f), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"dem-lab replay: {f}: row {row}: ") and why in err
    assert not (tmp_path / "out").exists()   # refused before anything is written


def test_a_csv_the_reader_refuses_exits_2_naming_file_row_and_column(tmp_path, capsys):
    f = write(tmp_path, f"{HEADER}\nA,soak,50,0,50,1,0,0,0\n")
    assert main(["replay", str(f), "--out", str(tmp_path / "out")]) == 2
    assert f"{f}: row 2, column 'stage': unknown stage 'soak'" in capsys.readouterr().err


def test_synthetic_file_is_marked_and_replays_the_template_path(tmp_path):
    """``synthesize``: the file made by dem-lab carries SYNTHETIC and the truth, its rows hold what the DEM
    measured at each anchor (stress ratio of shear rows, void ratio, strains from the first row), and
    replaying it gives the template's stages (shear increments as realised by the DEM)."""
    from dem_lab.calibration.replay import QUANTITIES, lab_observations
    from dem_lab.calibration.synthetic import synthesize

    template = write(tmp_path, LAB, "template.csv")
    syn = synthesize(template, tmp_path / "syn.csv", tmp_path / "work", {"b": 0.01, "friction": 20.0},
                     seed=7, n=80)
    assert syn.read_text().startswith("# SYNTHETIC") and "b = 0.01, friction = 20" in syn.read_text()
    want, got = plan(template), plan(syn)
    for t, g in zip(want, got, strict=True):
        assert g.lab.synthetic
        assert [s["stage"] for s in g.stages] == [s["stage"] for s in t.stages]
        for a, b in zip(t.stages, g.stages, strict=True):
            if a["stage"] == "shear":
                assert b["axial_strain"] == pytest.approx(a["axial_strain"], rel=0.05)
            else:   # the template's stresses, suctions and held ratios
                assert b.keys() == a.keys()
                for k in a:
                    assert b[k] == (a[k] if isinstance(a[k], str) else pytest.approx(a[k], rel=1e-5))
        ends = stage_ends(read_dataset(tmp_path / "work" / f"{t.test_id}.nc"))
        obs = lab_observations(g)
        for j, step in enumerate(g.steps):
            assert g.lab.rec["e"][j] == pytest.approx(ends["e"][step.anchor], rel=1e-5)
            if "ratio" in step.compare:
                assert obs["ratio"][j] == pytest.approx(ends["stress_ratio"][step.anchor], rel=1e-4)
        assert set(QUANTITIES) >= {k for s in g.steps for k in s.compare}
