"""Speed against error of every fidelity knob on two reference scenes of the virtual cell.

Reference scenes (seed section 3.2, Table I, protocol ``PROTOCOL``), on ``Specimen.paper(n, seed)``:

* **A** ``set_adhesion(20 N)``, isotropic compression through ``LEVELS_A`` (kPa), each held to
  equilibrium, then ``wet()`` at 100 kPa. Measured: ``e`` at every level (the compression curve,
  seed Fig. 6) and the collapse ``de = e(before wetting) - e(after wetting)``.
* **B** ``set_adhesion(5 N)``, ``compress(196 kPa)``, ``shear("constant_p")`` to 5 % axial strain.
  Measured: ``e`` at 196 kPa and the peak principal stress ratio (seed Fig. 8), taken as the
  largest mean of ``sigma1 / sigma3`` over the shear records in bins of ``PEAK_BIN`` axial strain
  (a small specimen's stress ratio jumps by +-0.3 from record to record; the bin mean is what a
  smooth curve through the records would show, and it does not grow with the number of records).
  So that every knob row samples the shear alike, its ``record_interval`` is scaled by
  ``dt_ref I_ref / (dt I)`` (same axial strain per record as the reference), except in the
  ``recording`` and ``preset`` rows, which keep their own.

Each knob of :class:`~dem_lab.cell.Fidelity` is varied in turn from ``REFERENCE`` (the finest
settings) on the same specimen; every row reports wall and CPU seconds, DEM steps, and the
absolute errors against the reference: ``err_e`` the largest ``|e - e_ref|`` over the recorded
stress levels of both scenes, ``err_de`` the collapse error ``|de - de_ref|``, ``err_peak``
``|peak - peak_ref|``. The inertial number ``I = eps_dot d sqrt(rho / p)`` is GDR MiDi (2004);
the time step is a fraction of :func:`~dem_lab.core.critical_time_step`.

Physics switches that stay on in the lab, shown here by turning them off (bench-only
construction, no kernel change): ``no_rotation`` zeroes ``Simulation.inv_inertia`` (discs never
spin; seed section 3.1 gives 3 DOF per disc) and ``no_tangential_history`` sets
``ks_pp = ks_pw = 0`` (the tangential force is the dashpot plus the Coulomb limit only). Both run at
the reference's absolute ``dt``.

The specimen-size knob runs ``SIZE_FIDELITY`` on ``--sizes`` x ``--size-seeds``; its reference
is the largest size, seed 0; each (size, seed) row has its error against it, and ``spread_*``
the range (max - min) of each metric over the seeds of that size (specimen realisation). Two
``noise`` rows re-run the reference with ``dt`` x 0.999 and x 1.001: the chaotic divergence of
one realisation, the error floor below which a knob's error means nothing. The ``preset`` knob
compares ``Fidelity.paper()`` and ``Fidelity.quick()`` on ``--preset-seeds`` specimens, each
against the reference on the same specimen, with paper's own noise floor. Recording knobs
(``record_interval``, ``n_angle_bins``) do not change the dynamics; their rows measure what
output costs, and ``record_cost`` times one record directly. All runs of one invocation are
sequential in one process, so its time ratios hold; CPU seconds (``time.process_time``) are
reported beside wall seconds because the machine may be shared.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from ..cell import Fidelity, StageError, TriaxialCell
from ..core import Material, SimulationError, critical_time_step
from ..specimen import Specimen

PROTOCOL = "speed-error-v1"
LEVELS_A = (2.0, 10.0, 25.0, 50.0, 100.0)  # kPa, scene A compression levels; wetting at the last
P_S_A = 20.0   # N, scene A adhesive force (seed Fig. 6 uses 0, 5, 10, 20 N)
P_S_B = 5.0    # N, scene B adhesive force
P_B = 196.0    # kPa, scene B mean stress (seed Fig. 8)
STRAIN_B = 0.05  # scene B axial strain of the shear
PEAK_BIN = 0.005  # axial strain per bin of the peak stress ratio

#: The converged reference: finest time step, slowest loading, tightest equilibrium, no local damping.
REFERENCE = Fidelity(dt=None, dt_fraction=0.15, local_damping=0.0, inertial_number=5e-4, stress_tol=0.002,
                     unbalanced_tol=0.001, servo_gain=1.0, servo_integral_gain=0.3, servo_interval=20,
                     record_interval=2000, max_stage_steps=6_000_000, wet_increments=20, n_angle_bins=18)
SIZE_FIDELITY = "paper"

#: knob -> [(setting label, Fidelity changes or a physics switch)], each from REFERENCE
KNOBS = {
    "dt": [(f"dt_fraction={f:g}", {"dt_fraction": f}) for f in (0.075, 0.25, 0.33, 0.4)]
    + [("dt=2e-7 s (seed)", {"dt": 2e-7})],
    "inertial_number": [(f"I={v:g}", {"inertial_number": v}) for v in (2.5e-4, 1e-3, 2e-3, 5e-3, 1e-2)],
    "tolerance": [(f"stress_tol={s:g}, unbalanced_tol={u:g}", {"stress_tol": s, "unbalanced_tol": u})
                  for s, u in ((0.001, 0.0005), (0.005, 0.0025), (0.01, 0.005), (0.01, 0.01), (0.02, 0.02),
                               (0.05, 0.05))],
    "local_damping": [(f"alpha={a:g}", {"local_damping": a}) for a in (0.05, 0.1, 0.2, 0.3, 0.5)],
    "mass_scale": [(f"mass_scale={m:g}", {"mass_scale": m}) for m in (2.0, 4.0, 10.0, 30.0)],
    "servo": [(f"servo_gain={g:g}", {"servo_gain": g}) for g in (0.25, 0.5, 2.0, 4.0)]
    + [(f"servo_integral_gain={g:g}", {"servo_integral_gain": g}) for g in (0.0, 1.0)]
    + [(f"servo_interval={k}", {"servo_interval": k}) for k in (5, 100)],
    "wet_increments": [(f"wet_increments={k}", {"wet_increments": k}) for k in (1, 2, 5, 10, 40)],
    "recording": [(f"record_interval={k}", {"record_interval": k}) for k in (500, 50_000)]
    + [(f"n_angle_bins={k}", {"n_angle_bins": k}) for k in (4, 180)],
    "physics": [("rotation off", "no_rotation"), ("tangential history off", "no_tangential_history")],
    "noise": [("reference, dt x 0.999", "dt_x0.999"), ("reference, dt x 1.001", "dt_x1.001")],
}


# ------------------------------------------------------------------------------------ scenes
def make_cell(spec: Specimen, fidelity: Fidelity, switch: str | None = None) -> TriaxialCell:
    """A cell on ``spec``; ``switch`` turns a physics ingredient off (module docstring)."""
    material = Material()
    if switch is not None:
        factor = float(switch.split("_x")[1]) if switch.startswith("dt_x") else 1.0
        fidelity = replace(fidelity, dt=dt_of(fidelity, spec) * factor)
    if switch == "no_tangential_history":
        material = replace(material, ks_pp=0.0, ks_pw=0.0)
    cell = TriaxialCell(spec, material=material, fidelity=fidelity, progress=False)
    if switch == "no_rotation":
        cell.sim.inv_inertia[:] = 0.0
    return cell


def scene_a(cell: TriaxialCell) -> dict:
    """Scene A: compression curve with ``P_s`` = 20 N and the collapse on wetting at 100 kPa."""
    cell.set_adhesion(P_S_A)
    e_curve = []
    for p in LEVELS_A:
        cell.compress(p)
        e_curve.append(float(cell.results.e.values[-1]))
    steps = cell.sim.step_count
    cell.wet()
    e_wet = float(cell.results.e.values[-1])
    return {"e_curve": e_curve, "e_wet": e_wet, "de": e_curve[-1] - e_wet, "steps_A_compress": steps,
            "steps_A_wet": cell.sim.step_count - steps}


def scene_b(cell: TriaxialCell) -> dict:
    """Scene B: ``P_s`` = 5 N, compression to 196 kPa, shear at constant p to 5 % axial strain."""
    cell.set_adhesion(P_S_B)
    cell.compress(P_B)
    e_b = float(cell.results.e.values[-1])
    steps = cell.sim.step_count
    cell.shear("constant_p", axial_strain=STRAIN_B)
    r = cell.results
    shear = r.stage.values == "shear"
    return {"e_196": e_b, "peak_ratio": peak_ratio(r.eps1.values[shear], r.stress_ratio.values[shear]),
            "peak_ratio_raw": float(np.nanmax(r.stress_ratio.values[shear])), "shear_records": int(shear.sum()),
            "steps_B_compress": steps, "steps_B_shear": cell.sim.step_count - steps,
            "p_shear_range": [float(r.p.values[shear].min()), float(r.p.values[shear].max())]}


def peak_ratio(eps1, ratio, width: float = PEAK_BIN) -> float:
    """Largest bin mean of ``ratio`` over bins of ``width`` axial strain from the first record."""
    bins = np.floor((eps1 - eps1[0]) / width).astype(int)
    with np.errstate(all="ignore"):
        return float(np.nanmax([np.nanmean(ratio[bins == b]) for b in np.unique(bins)]))


def dt_of(fid: Fidelity, spec: Specimen) -> float:
    """The time step (s) a cell with ``fid`` uses on ``spec`` (Table I material)."""
    return fid.dt or fid.dt_fraction * critical_time_step(spec.radius, Material(), fid.mass_scale)


def aligned(fid: Fidelity, spec: Specimen) -> Fidelity:
    """``fid`` with ``record_interval`` giving the reference's axial strain per shear record."""
    scale = dt_of(REFERENCE, spec) * REFERENCE.inertial_number / (dt_of(fid, spec) * fid.inertial_number)
    return replace(fid, record_interval=max(1, round(REFERENCE.record_interval * scale)))


def run_setting(spec: Specimen, fidelity: Fidelity, switch: str | None = None) -> dict:
    """Both scenes at one setting: metrics, wall/CPU seconds, steps, status (failures are kept)."""
    out = {"seconds": 0.0, "cpu_seconds": 0.0, "steps": 0, "status": "ok"}
    for name, scene in (("A", scene_a), ("B", scene_b)):
        try:
            cell = make_cell(spec, fidelity, switch)
        except ValueError as exc:  # the cell refuses an unstable dt
            out["status"] = f"refused: {exc}"
            return out
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            out.update(scene(cell))
        except (StageError, SimulationError) as exc:
            out["status"] = f"scene {name} failed: {str(exc)[:160]}"
        out[f"seconds_{name}"] = time.perf_counter() - t0
        out[f"cpu_seconds_{name}"] = time.process_time() - c0
        out[f"steps_{name}"] = int(cell.sim.step_count)
        out["seconds"] += out[f"seconds_{name}"]
        out["cpu_seconds"] += out[f"cpu_seconds_{name}"]
        out["steps"] += out[f"steps_{name}"]
        out["dt"] = cell.sim.dt
    return out


SIGNED = ("e_196", "de", "peak_ratio")  # metrics whose mean signed difference between presets is reported


def errors(row: dict, ref: dict) -> dict:
    """Absolute errors of ``row`` against ``ref`` (NaN where either failed)."""
    def get(d, k):
        return np.asarray(d.get(k, np.nan), dtype=float)
    e, e_ref = (np.r_[get(d, "e_curve"), get(d, "e_196")] for d in (row, ref))
    e_err = np.abs(e - e_ref) if e.shape == e_ref.shape else np.array([math.nan])
    return {"err_e": float(np.max(e_err)),
            "err_de": float(abs(get(row, "de") - get(ref, "de"))),
            "err_peak": float(abs(get(row, "peak_ratio") - get(ref, "peak_ratio")))}


def record_cost(spec: Specimen, bins=(18, 180), repeats: int = 50) -> dict:
    """Seconds of one record (``recording.Recorder.record``: fabric, rho and Love-Weber sums) against one
    DEM step, on ``spec`` compressed to 50 kPa at ``Fidelity.quick()``."""
    cell = make_cell(spec, Fidelity.quick())
    cell.compress(50.0)
    t0 = time.perf_counter()
    cell.sim.run(2000)
    step_s = (time.perf_counter() - t0) / 2000
    out = {"n": spec.n, "step_seconds": step_s}
    for b in bins:
        cell.fidelity = replace(cell.fidelity, n_angle_bins=b)
        cell.records.n_angle_bins = b
        cell.records.rows.clear()
        t0 = time.perf_counter()
        for _ in range(repeats):
            cell.recorder.record("compress", cell.stage_index, cell.suction)
        out[f"record_seconds_bins{b}"] = (time.perf_counter() - t0) / repeats
        out[f"record_in_steps_bins{b}"] = out[f"record_seconds_bins{b}"] / step_s
    return out


# ------------------------------------------------------------------------------------ sweep
def machine() -> dict:
    from .machine import machine_info

    return machine_info()


def sweep(n: int = 400, seed: int = 0, knobs=None, sizes=(200, 400, 800, 1600, 3200, 5443), size_seeds: int = 3,
          preset_seeds: int = 1, progress=None, on_row=None) -> dict:
    """Run the reference, every knob setting, the presets and the size knob; return the result dict."""
    say = progress or (lambda msg: None)
    knobs = list(KNOBS) + ["preset", "size"] if knobs is None else list(knobs)
    spec = Specimen.paper(n=n, seed=seed)
    make_cell(Specimen.paper(n=120, seed=7), Fidelity.quick()).compress(5.0)  # compile / load kernels
    result = {"benchmark": "speed-error", "protocol": PROTOCOL, "n": n, "seed": seed,
              "reference": asdict(REFERENCE), "machine": machine(),
              "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"), "rows": []}

    def add(knob, label, fid, switch=None, spec_=spec, ref=None):
        say(f"{knob}: {label} ...")
        row = {"knob": knob, "setting": label, "n": spec_.n, "seed": int(spec_.info.get("seed", -1)),
               "fidelity": asdict(fid), **run_setting(spec_, fid, switch)}
        result["rows"].append(row)
        if ref is not None:
            row.update(errors(row, ref), ref_cpu_seconds=ref["cpu_seconds"], ref_steps=ref["steps"])
        say(f"  {row['status']}: {row['seconds']:.1f} s, {row['steps']} steps, " + ", ".join(
            f"{k} {row[k]:.4g}" for k in ("de", "peak_ratio", "err_e", "err_de", "err_peak") if k in row))
        if on_row:
            on_row(result)
        return row

    ref = None
    if knobs != ["size"]:  # the size knob has its own reference
        ref = add("reference", "REFERENCE", REFERENCE)
        ref.update(errors(ref, ref), ref_cpu_seconds=ref["cpu_seconds"], ref_steps=ref["steps"])
    for knob in knobs:
        if knob == "preset":
            preset_sweep(result, n, seed, preset_seeds, ref, add)
        elif knob == "size":
            size_sweep(result, sizes, size_seeds, add)
        else:
            for label, change in KNOBS[knob]:
                if isinstance(change, str):
                    add(knob, label, REFERENCE, switch=change, ref=ref)  # same dt: same record spacing
                else:
                    fid = replace(REFERENCE, **change)
                    add(knob, label, fid if knob == "recording" else aligned(fid, spec), ref=ref)
    if "recording" in knobs:
        say("record cost ...")
        result["record_cost"] = record_cost(spec)
    result["machine"]["load_average_end"] = list(os.getloadavg())
    return result


def preset_sweep(result: dict, n: int, seed: int, seeds: int, ref: dict, add) -> None:
    """``Fidelity.paper()``, the same with ``dt`` x 0.999 (its noise floor) and ``Fidelity.quick()``
    on ``seeds`` specimens (``seed``, ``seed + 1``, ...), each against the reference on the same
    specimen. ``result["quick_vs_paper"]`` holds, per seed, the errors of quick against paper and of
    the perturbed paper against paper, their means over seeds, the mean signed difference
    quick - paper with its standard error, and the CPU-time and step ratios over all seeds."""
    per_seed = []
    for s in range(seed, seed + seeds):
        spec = Specimen.paper(n=n, seed=s)
        ref_s = ref if s == seed else add("preset", f"REFERENCE, seed {s}", REFERENCE, spec_=spec)
        paper = add("preset", f"Fidelity.paper(), seed {s}", Fidelity.paper(), spec_=spec, ref=ref_s)
        noise = add("preset", f"Fidelity.paper() dt x 0.999, seed {s}", Fidelity.paper(), "dt_x0.999", spec_=spec,
                    ref=ref_s)
        quick = add("preset", f"Fidelity.quick(), seed {s}", Fidelity.quick(), spec_=spec, ref=ref_s)
        noise_err = {f"noise_{k}": v for k, v in errors(noise, paper).items()}
        per_seed.append({"seed": s, **errors(quick, paper), **noise_err,
                         **{f"diff_{k}": quick.get(k, math.nan) - paper.get(k, math.nan) for k in SIGNED},
                         "cpu_paper": paper["cpu_seconds"], "cpu_quick": quick["cpu_seconds"],
                         "steps_paper": paper["steps"], "steps_quick": quick["steps"]})
    summary = {"per_seed": per_seed}
    for k in ("err_e", "err_de", "err_peak", "noise_err_e", "noise_err_de", "noise_err_peak"):
        v = np.array([p[k] for p in per_seed])
        summary[f"mean_{k}"], summary[f"max_{k}"] = float(np.mean(v)), float(np.max(v))
    for k in SIGNED:
        v = np.array([p[f"diff_{k}"] for p in per_seed])
        summary[f"bias_{k}"] = float(np.mean(v))
        summary[f"bias_{k}_se"] = float(np.std(v, ddof=1) / math.sqrt(v.size)) if v.size > 1 else math.nan
    summary["cpu_ratio"] = sum(p["cpu_paper"] for p in per_seed) / sum(p["cpu_quick"] for p in per_seed)
    summary["steps_ratio"] = sum(p["steps_paper"] for p in per_seed) / sum(p["steps_quick"] for p in per_seed)
    result["quick_vs_paper"] = summary


def size_sweep(result: dict, sizes, seeds: int, add) -> None:
    """Specimen-size rows at ``SIZE_FIDELITY``; reference = largest size, seed 0; spread over seeds."""
    fid = getattr(Fidelity, SIZE_FIDELITY)()
    sizes = sorted(sizes)
    ref = add("size", f"n={sizes[-1]} (reference), seed 0", fid, spec_=Specimen.paper(n=sizes[-1], seed=0))
    rows = {sizes[-1]: [ref]}
    for n in sizes:
        for s in range(seeds):
            if n == sizes[-1] and s == 0:
                continue
            rows.setdefault(n, []).append(add("size", f"n={n}, seed {s}", fid, spec_=Specimen.paper(n=n, seed=s)))
    for rs in rows.values():
        for r in rs:
            r.update(errors(r, ref), ref_cpu_seconds=ref["cpu_seconds"], ref_steps=ref["steps"])
        spread = {}
        for k in ("de", "peak_ratio", "e_196"):
            v = np.array([r.get(k, np.nan) for r in rs], dtype=float)
            spread[f"spread_{k}"] = float(np.ptp(v)) if len(v) > 1 and np.all(np.isfinite(v)) else math.nan
        for r in rs:
            r.update(spread)


# ------------------------------------------------------------------------------------ output
COLUMNS = ("knob", "setting", "n", "seconds", "cpu_seconds", "speedup", "steps", "e_196", "de", "peak_ratio",
           "err_e", "err_de", "err_peak", "status")


def table_rows(result: dict) -> list[dict]:
    """Rows with ``speedup`` (CPU seconds of the row's reference / the row's) filled in."""
    out = []
    for r in result["rows"]:
        r = dict(r)
        cpu = r["cpu_seconds"]
        r["speedup"] = r.get("ref_cpu_seconds", math.nan) / cpu if cpu > 0 else math.nan
        out.append(r)
    return out


def markdown(result: dict) -> str:
    """The speed-error table as markdown."""
    def fmt(v):
        if isinstance(v, float):
            return "-" if math.isnan(v) else (f"{v:.3g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.1e}")
        return str(v)
    head = ["knob", "setting", "n", "wall s", "CPU s", "speed-up", "steps", "e(196 kPa)", "de", "peak ratio",
            "err e", "err de", "err peak", "status"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in table_rows(result):
        status = "ok" if r["status"] == "ok" else "FAILED: " + r["status"].replace("|", "/")
        lines.append("| " + " | ".join(fmt(r.get(k, math.nan)) if k != "status" else status for k in COLUMNS) + " |")
    m = result["machine"]
    rc = result.get("record_cost")
    notes = [f"Protocol {result['protocol']}, specimen n = {result['n']} seed {result['seed']}; {m['cpu']}, "
             f"{m['cpus']} cores, load average {m['load_average'][0]:.2f} at start, "
             f"{m.get('load_average_end', [math.nan])[0]:.2f} at end; {result['date']}.",
             "speed-up = CPU seconds of the row's reference (same specimen; size rows: the largest size) / the "
             "row's. e(196 kPa): scene B after compression with P_s = 5 N."]
    qp = result.get("quick_vs_paper")
    if qp:
        notes.append(
            f"quick vs paper over {len(qp['per_seed'])} specimens (mean / max over specimens; in brackets the "
            f"same for paper with dt x 0.999, the noise floor): |de| error {qp['mean_err_de']:.2g} / "
            f"{qp['max_err_de']:.2g} ({qp['mean_noise_err_de']:.2g} / {qp['max_noise_err_de']:.2g}), e error "
            f"{qp['mean_err_e']:.2g} / {qp['max_err_e']:.2g} ({qp['mean_noise_err_e']:.2g} / "
            f"{qp['max_noise_err_e']:.2g}), peak ratio error {qp['mean_err_peak']:.2g} / {qp['max_err_peak']:.2g} "
            f"({qp['mean_noise_err_peak']:.2g} / {qp['max_noise_err_peak']:.2g}); mean signed quick - paper: "
            + ", ".join(f"{k} {qp[f'bias_{k}']:+.2g} +- {qp[f'bias_{k}_se']:.1g}" for k in SIGNED)
            + f"; quick {qp['cpu_ratio']:.1f}x faster (CPU), {qp['steps_ratio']:.1f}x fewer steps.")
    if rc:
        notes.append(f"One record at n = {rc['n']}: {rc['record_seconds_bins18'] * 1e3:.2f} ms with 18 bins "
                     f"({rc['record_in_steps_bins18']:.0f} DEM steps), {rc['record_seconds_bins180'] * 1e3:.2f} ms "
                     f"with 180 bins ({rc['record_in_steps_bins180']:.0f} steps).")
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n"


def pareto_plot(result: dict, path: Path) -> None:
    """Time against error, one panel per error measure, log-log (zero errors drawn at the floor)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in table_rows(result) if r["knob"] != "reference"]
    knobs = sorted({r["knob"] for r in rows})
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8), constrained_layout=True)
    floor = 1e-5
    for ax, (key, name) in zip(axes, (("err_e", "e along the compression curve"), ("err_de", "collapse de"),
                                      ("err_peak", "peak stress ratio")), strict=True):
        for k, knob in enumerate(knobs):
            rs = [r for r in rows if r["knob"] == knob and math.isfinite(r.get(key, math.nan))]
            label = f"{knob} ({SIZE_FIDELITY}(), vs largest n)" if knob == "size" else knob
            ax.scatter([r["cpu_seconds"] for r in rs], [max(r[key], floor) for r in rs], label=label,
                       marker="os^vD<>ph*PX"[k % 12], color=plt.cm.tab20(k % 20), s=40)
            for r in rs:
                if knob == "preset":
                    ax.annotate(r["setting"], (r["cpu_seconds"], max(r[key], floor)), fontsize=7)
        noise = [r[key] for r in rows if r["knob"] == "noise" and math.isfinite(r.get(key, math.nan))]
        if noise:
            ax.axhline(max(max(noise), floor), color="grey", ls=":", lw=1, label="noise floor")
        refs = [r["cpu_seconds"] for r in result["rows"] if r["knob"] == "reference"]
        for k, cpu in enumerate(refs):
            ax.axvline(cpu, color="k", ls="--", lw=0.8, label="reference (knob rows)" if k == 0 else None)
        ax.set(xscale="log", yscale="log", xlabel="CPU seconds (scenes A + B)", ylabel=f"|error| in {name}",
               title=name)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"dem-lab speed against error, n = {result['n']} ({result['date']})")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write(result: dict, out: Path, plot: bool = True) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "speed_error.json").write_text(json.dumps(result, indent=1, default=float))
    (out / "speed_error.md").write_text(markdown(result))
    if plot:
        pareto_plot(result, out / "speed_error.png")


def add_arguments(p) -> None:
    p.add_argument("--n", type=int, default=400, help="discs of the knob specimen (default 400)")
    p.add_argument("--seed", type=int, default=0, help="specimen seed of the knob rows (default 0)")
    p.add_argument("--out", default="speed-error", help="directory for speed_error.{md,json,png}")
    p.add_argument("--knobs", default=None,
                   help=f"comma-separated subset of {', '.join(list(KNOBS) + ['preset', 'size'])} (default all)")
    p.add_argument("--sizes", default="200,400,800,1600,3200,5443", help="specimen sizes of the size knob")
    p.add_argument("--size-seeds", type=int, default=3, help="seeds per size (spread of the realisation)")
    p.add_argument("--preset-seeds", type=int, default=3,
                   help="specimens (seeds from --seed) on which paper() and quick() are compared (default 3)")
    p.add_argument("--json", action="store_true", help="print the result JSON on stdout")


def main(args) -> int:
    knobs = args.knobs.split(",") if args.knobs else None
    bad = [k for k in knobs or [] if k not in KNOBS and k not in ("preset", "size")]
    if bad:
        raise SystemExit(f"--knobs: unknown {bad}; choose from {list(KNOBS) + ['preset', 'size']}")
    out = Path(args.out)
    result = sweep(n=args.n, seed=args.seed, knobs=knobs, sizes=[int(s) for s in args.sizes.split(",")],
                   size_seeds=args.size_seeds, preset_seeds=args.preset_seeds,
                   progress=lambda m: print(m, file=sys.stderr, flush=True), on_row=lambda r: write(r, out, plot=False))
    write(result, out)
    if args.json:
        print(json.dumps(result, default=float))
    else:
        print(markdown(result))
    return 0
