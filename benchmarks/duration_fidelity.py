"""Does a duration-controlled test give the same answer at quick and at paper fidelity?

A stage duration is physical time: under density scaling the cell holds a stage for
``duration * sqrt(mass_scale)`` of simulated time (docs/physics.md, "Stage control"). This script
runs the same tests on the same specimens at ``Fidelity.quick()`` and ``Fidelity.paper()`` and, as
the noise floor, at paper with its time step changed by 0.1 % (``dt x 0.999``: a result is chaotic
at round-off level, docs/fidelity.md), all with the same stage duration:

* ``saturated``: P_s = 0 compressed through 1, 2, 5, 10, 20, 50, 100 kPa: e at the end of each stage;
* ``collapse``: P_s = 20 N compressed to 100 kPa through the same stages, wetted in 4 increments: de.

It prints per seed and variant the void ratios and the collapse, and the largest and mean differences
quick - paper and noise - paper, and writes them as JSON. Usage::

    python benchmarks/duration_fidelity.py --duration 0.001 --seeds 0 1 2 3 4 \
        --out benchmarks/results/duration_fidelity.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from dem_lab import Fidelity, Specimen, TriaxialCell
from dem_lab.bench.machine import machine_info

LADDER = (1, 2, 5, 10, 20, 50, 100)   # kPa


def variants() -> dict:
    paper = Fidelity.paper()
    return {"quick": Fidelity.quick(), "paper": paper, "noise": Fidelity.paper(dt=paper.dt * 0.999)}


def run(fidelity: Fidelity, specimen: Specimen, duration: float, p_s: float, wet: bool) -> dict:
    cell = TriaxialCell(specimen, fidelity=fidelity, progress=False, stage_duration=duration)
    cell.set_adhesion(p_s)
    e = []
    for p in LADDER:
        cell.compress(p)
        e.append(float(cell.results.e.values[-1]))
    out = {"e": e, "steps": int(cell.sim.step_count)}
    if wet:
        cell.wet(increments=4)
        out["de"] = e[-1] - float(cell.results.e.values[-1])
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=800)
    ap.add_argument("--duration", type=float, default=0.001, help="stage duration, s of physical time")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    rows = []
    for seed in args.seeds:
        spec = Specimen.paper(n=args.n, seed=seed)
        for name, fid in variants().items():
            t0 = time.process_time()
            sat = run(fid, spec, args.duration, 0.0, wet=False)
            col = run(fid, spec, args.duration, 20.0, wet=True)
            rows.append({"seed": seed, "variant": name, "e_saturated": sat["e"], "de_20N_100kPa": col["de"],
                         "e_20N_100kPa": col["e"][-1], "cpu_seconds": time.process_time() - t0})
            print(f"seed {seed} {name:6s} e_sat = {' '.join(f'{x:.4f}' for x in sat['e'])}  "
                  f"de(20 N, 100 kPa) = {col['de']:.4f}  ({rows[-1]['cpu_seconds']:.0f} s CPU)", flush=True)
    summary = {}
    for name in ("quick", "noise"):
        d_e, d_de = [], []
        for seed in args.seeds:
            a = next(r for r in rows if r["seed"] == seed and r["variant"] == name)
            b = next(r for r in rows if r["seed"] == seed and r["variant"] == "paper")
            d_e.append(np.abs(np.subtract(a["e_saturated"], b["e_saturated"])).max())
            d_de.append(a["de_20N_100kPa"] - b["de_20N_100kPa"])
        summary[name] = {"max_abs_e_saturated": float(np.max(d_e)), "mean_abs_e_saturated": float(np.mean(d_e)),
                         "max_abs_de": float(np.max(np.abs(d_de))), "mean_de": float(np.mean(d_de))}
        print(f"{name} - paper: e (saturated curve) max |diff| {summary[name]['max_abs_e_saturated']:.4f}, "
              f"mean {summary[name]['mean_abs_e_saturated']:.4f}; de max |diff| {summary[name]['max_abs_de']:.4f}, "
              f"mean diff {summary[name]['mean_de']:+.4f}")
    cpu = {name: sum(r["cpu_seconds"] for r in rows if r["variant"] == name) for name in variants()}
    print("CPU seconds:", {k: round(v) for k, v in cpu.items()}, f"quick / paper {cpu['quick'] / cpu['paper']:.2f}")
    if args.out:
        args.out.write_text(json.dumps({"machine": machine_info(), "duration_s": args.duration, "n": args.n,
                                        "rows": rows, "summary": summary, "cpu_seconds": cpu}, indent=1))


if __name__ == "__main__":
    main()
