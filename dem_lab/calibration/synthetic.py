"""A SYNTHETIC lab file made by dem-lab itself at known parameters, for identifiability studies.

The template CSV gives the path (stages, stresses, suctions, shear strain increments); each test is
replayed once, at the true parameters, on a specimen seed the calibration does not use (one lab
specimen per test), and its rows are rewritten with what the DEM measured at each row's anchor stage:
strains from the first row, the void ratio and, on shear rows, the stress ratio (as the deviator ``q``
at the template's p). The file carries a ``# SYNTHETIC`` comment (docs/lab_csv.md) with the truth.
"""

from __future__ import annotations

import csv
from pathlib import Path

from .calibrate import overrides, parse_priors
from .replay import plan, programme_text, stage_ends

COLUMNS = ["test_id", "stage", "p [kPa]", "q [kPa]", "s [kPa]", "e [1]", "eps1 [1]", "eps3 [1]", "epsv [1]"]


def synthesize(template, out_csv, work_dir, truth: dict[str, float], seed: int = 1000, n: int = 200,
               workers: int = 1, progress: bool | None = False) -> Path:
    """Write ``out_csv`` from ``template`` replayed at ``truth`` (``{"b": ..., "friction": ...}``) on
    specimen seed ``seed`` into ``work_dir``; returns the CSV's path."""
    from dem_lab.paths import parse_programme, run_programme
    from dem_lab.validation import read_dataset

    template, out_csv, work_dir = Path(template), Path(out_csv), Path(work_dir)
    tests = plan(template)
    pri = parse_priors(",".join(truth))
    text = programme_text(tests, template.name, name="synthetic", n=n, seed=seed, replicates=1,
                          **overrides(pri, list(truth.values())))
    work_dir.mkdir(parents=True, exist_ok=True)
    (work_dir / "replay.toml").write_text(text, encoding="utf-8")
    manifest = run_programme(parse_programme(text, str(work_dir / "replay.toml")), work_dir, workers,
                             progress=progress)
    failed = [tid for tid, t in manifest.tests.items() if t["status"] != "done"]
    if failed:
        raise RuntimeError(f"{work_dir}: synthetic runs not done: {failed}")
    rows = []
    for rt in tests:
        ends = stage_ends(read_dataset(work_dir / f"{rt.test_id}.nc"))
        a0 = rt.steps[0].anchor
        for j, st in enumerate(rt.steps):
            a = st.anchor
            p, q = float(rt.lab.rec["p"][j]), float(rt.lab.rec["q"][j])
            if st.lab_stage == "shear":   # the measured ratio R at the template's p: sigma3 = 3p/(R+2)
                ratio = float(ends["stress_ratio"][a])
                q = (ratio - 1.0) * 3.0 * p / (ratio + 2.0)
            rows.append([rt.test_id, st.lab_stage, f"{p:.6g}", f"{q:.6g}", f"{float(rt.lab.bond[j]):.6g}",
                         f"{float(ends['e'][a]):.6g}"]
                        + [f"{float(ends[k][a] - ends[k][a0]):.6g}" for k in ("eps1", "eps3", "epsv")])
    truth_text = ", ".join(f"{k} = {v:g}" for k, v in truth.items())
    with open(out_csv, "w", newline="", encoding="utf-8") as f:
        f.write(f"# SYNTHETIC - made by dem-lab from {template.name} at {truth_text}; specimen seed {seed}, "
                f"{n} discs, each test replayed once; not laboratory data\n")
        w = csv.writer(f, lineterminator="\n")
        w.writerow(COLUMNS)
        w.writerows(rows)
    return out_csv
