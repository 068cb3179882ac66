"""The replay report: each DEM test overlaid on its lab test on the quantities the two can share.

A 2D assembly of discs is not a clay: its void ratio is an area ratio of rigid discs (about 0.2-0.26)
where a compacted clay has 0.6-1.4, and its isotropic axial strain is half of its volumetric strain
where a triaxial specimen's is a third. What both share is the *change* of state: the volumetric
strain change (the relative change of void ratio, ``de/(1+e)``, the same definition in 2D and 3D),
the axial strain change where the stresses are anisotropic (wetting during shear), the principal
stress ratio ``sigma1/sigma3`` (kept by the stress mapping, ``replay`` module docstring) and the
collapse strain of each wetting step. Absolute void ratios are not compared.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .replay import QUANTITIES, ReplayTest, lab_observations, replicate_observations

REPORT = "replay_report.md"
TABLE = "replay_compare.csv"
FIGURE = "replay.png"
WHY = __doc__.split("\n\n", 1)[1].strip()


def comparison_rows(tests: list[ReplayTest], out) -> list[dict]:
    """One row per lab row and compared quantity: lab value, DEM mean, min, max and standard deviation
    over the replicates (nan with one replicate)."""
    rows = []
    for rt in tests:
        lab, dem = lab_observations(rt), replicate_observations(rt, out)
        for j, st in enumerate(rt.steps):
            for k in st.compare:
                v = dem[k][:, j]
                rows.append({"test_id": rt.test_id, "row": st.row, "lab_stage": st.lab_stage, "quantity": k,
                             "lab": lab[k][j], "dem_mean": float(np.mean(v)), "dem_min": float(np.min(v)),
                             "dem_max": float(np.max(v)),
                             "dem_sd": float(np.std(v, ddof=1)) if v.size > 1 else float("nan"),
                             "replicates": int(v.size)})
    return rows


def rmse(rows: list[dict]) -> dict[str, float]:
    """Root mean square of DEM mean minus lab, per quantity, over every compared row."""
    out = {}
    for k in QUANTITIES:
        d = [r["dem_mean"] - r["lab"] for r in rows if r["quantity"] == k and np.isfinite(r["lab"])]
        if d:
            out[k] = float(np.sqrt(np.mean(np.square(d))))
    return out


def write_table(rows: list[dict], path: Path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["test_id"])
        w.writeheader()
        w.writerows(rows)


def write_replay_report(tests: list[ReplayTest], out, csv_name: str, synthetic: bool) -> Path:
    """``out/replay_report.md`` (what is compared and why, one table per test, RMSE), the table
    ``out/replay_compare.csv`` and the overlay figure ``out/replay.png``; returns the report's path."""
    out = Path(out)
    rows = comparison_rows(tests, out)
    write_table(rows, out / TABLE)
    plot_overlay(tests, rows, out / FIGURE)
    tag = " (SYNTHETIC - not laboratory measurements)" if synthetic else ""
    lines = [f"# Replay of {csv_name}{tag}", "", "## What is compared, and why", "", WHY, ""]
    lines += [f"- `{k}`: {v}" for k, v in QUANTITIES.items()]
    lines += ["", f"Each lab row is reached at the end of one cell stage; the table `{TABLE}` lists every value. "
              "Strain changes are fractions (1), compression positive; DEM values are the mean over the "
              "replicates with their range.", "", f"![overlay]({FIGURE})", ""]
    for rt in tests:
        lines += [f"## {rt.test_id} ({rt.path})", "", "| row | lab stage | quantity | lab | DEM mean | DEM range |",
                  "|---|---|---|---|---|---|"]
        for r in rows:
            if r["test_id"] == rt.test_id:
                lines.append(f"| {r['row']} | {r['lab_stage']} | {r['quantity']} | {r['lab']:.4g} | "
                             f"{r['dem_mean']:.4g} | {r['dem_min']:.4g} - {r['dem_max']:.4g} |")
        wet = [r for r in rows if r["test_id"] == rt.test_id and r["lab_stage"] == "wet" and r["quantity"] == "depsv"]
        if wet:
            lines += ["", "Collapse (volumetric strain) per wetting step, lab / DEM: "
                      + ", ".join(f"row {r['row']}: {r['lab']:.4g} / {r['dem_mean']:.4g}" for r in wet)]
        lines.append("")
    lines += ["## RMSE per quantity (DEM mean - lab)", ""]
    lines += [f"- `{k}`: {v:.4g}" for k, v in rmse(rows).items()]
    path = out / REPORT
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _columns(rt: ReplayTest, rows: list[dict]):
    """``col(quantity, key)``: the values of ``key`` of test ``rt`` per row (NaN where not compared)."""
    by = {(r["row"], r["quantity"]): r for r in rows if r["test_id"] == rt.test_id}

    def col(q: str, key: str) -> np.ndarray:
        return np.array([by[(s.row, q)][key] if (s.row, q) in by else np.nan for s in rt.steps])
    return col


def plot_overlay(tests: list[ReplayTest], rows: list[dict], path: Path, bands: dict | None = None) -> None:
    """Per test: cumulative volumetric strain change against the row (lab line, DEM mean and range), and
    for shear tests the stress ratio against the lab's axial strain. ``bands`` (test id -> quantity ->
    (lo, mean, hi) arrays over rows) replaces the replicate range, e.g. by a posterior band."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(tests), 2, figsize=(10, 3.6 * len(tests)), squeeze=False)
    for rt, (a, b) in zip(tests, axes, strict=True):
        col = _columns(rt, rows)
        x = np.arange(len(rt.steps))
        lab = np.nancumsum(col("depsv", "lab"))
        a.plot(x, lab, "ko-", label="lab")
        if bands and rt.test_id in bands:
            lo, mid, hi = bands[rt.test_id]["epsv"]
        else:
            lo, mid, hi = (np.nancumsum(col("depsv", k)) for k in ("dem_min", "dem_mean", "dem_max"))
        a.plot(x, mid, "C0s-", label="DEM")
        a.fill_between(x, lo, hi, color="C0", alpha=0.25)
        a.set_xticks(x, [f"{s.row}\n{s.lab_stage}" for s in rt.steps], fontsize=7)
        a.set_ylabel("volumetric strain change from first row [1]")
        a.set_title(rt.test_id)
        a.legend(fontsize=8)
        shear = [j for j, s in enumerate(rt.steps) if "ratio" in s.compare]
        if not shear:
            b.axis("off")
            continue
        e1 = (rt.lab.rec["eps1"] - rt.lab.rec["eps1"][0])[shear]
        b.plot(e1, col("ratio", "lab")[shear], "ko-", label="lab")
        if bands and rt.test_id in bands:
            lo, mid, hi = (v[shear] for v in bands[rt.test_id]["ratio"])
        else:
            lo, mid, hi = (col("ratio", k)[shear] for k in ("dem_min", "dem_mean", "dem_max"))
        b.plot(e1, mid, "C0s-", label="DEM")
        b.fill_between(e1, lo, hi, color="C0", alpha=0.25)
        b.set_xlabel("lab axial strain from first row [1]")
        b.set_ylabel("principal stress ratio sigma1/sigma3")
        b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


CAL_REPORT = "calibration.md"
CAL_FIGURE = "calibration.png"


def write_calibration_report(result: dict, csv_path: Path, out: Path, seconds: float) -> Path:
    """``out/calibration.md``: posterior (mean, 95 % interval, correlation), RMSE per quantity, DEM runs
    and wall time, and ``out/calibration.png``: the best-fit curves with their band against the lab."""
    from .replay import plan

    tests = plan(csv_path)
    rows = [{"test_id": o["test_id"], "row": o["row"], "quantity": o["quantity"], "lab": o["lab"],
             "dem_mean": o["fit"], "dem_min": o["band"][0], "dem_max": o["band"][1]} for o in result["observations"]]
    plot_overlay(tests, rows, out / CAL_FIGURE)
    names = list(result["params"])
    s = result["settings"]
    lines = [f"# Calibration to {csv_path.name}" + (" (SYNTHETIC - not laboratory measurements)"
                                                   if tests[0].lab.synthetic else ""), "",
             f"{result['dem_runs']} DEM runs ({result['points']} parameter points x {len(tests)} tests x "
             f"{s['replay']['replicates']} replicates, {s['iterations']} iterations; {result['failed_points']} "
             f"points with a failed run left out); wall time of this session {seconds:.0f} s.", "",
             "| parameter | unit | prior | posterior mean | sd | 95 % interval |", "|---|---|---|---|---|---|"]
    for k, v in result["params"].items():
        lines.append(f"| {k} | {v['unit']} | {v['prior'][0]:.4g} - {v['prior'][1]:.4g} | {v['mean']:.4g} | "
                     f"{v['sd']:.3g} | {v['ci95'][0]:.4g} - {v['ci95'][1]:.4g} |")
    if len(names) > 1:
        lines += ["", "Posterior correlation:", "", "| | " + " | ".join(names) + " |",
                  "|---" * (len(names) + 1) + "|"]
        lines += [f"| {a} | " + " | ".join(f"{c:.2f}" for c in row) + " |"
                  for a, row in zip(names, result["correlation"], strict=True)]
    lines += ["", "RMSE per quantity against the lab (surface at the posterior mean; DEM replicate mean at the "
              "best evaluated point " + ", ".join(f"{k} = {v:.4g}" for k, v in
                                                  zip(names, result["best_point"]["theta"], strict=True)) + "):", ""]
    lines += [f"- `{k}`: {v['posterior_mean_surrogate']:.4g} / {v['best_dem_point']:.4g}"
              for k, v in result["rmse"].items()]
    lines += ["", f"![best fit]({CAL_FIGURE})", "",
              "The figure shows the lab curves, the response surface at the posterior mean and its band: per row the "
              "2.5-97.5 % range of the surface over the posterior widened by 1.96 noise sd (replicate scatter and "
              "surface error), summed along the curve for the volumetric strain (so the band there is wide).", ""]
    path = out / CAL_REPORT
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
