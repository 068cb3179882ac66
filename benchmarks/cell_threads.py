"""Threads in the cell: one paper specimen compressed by the servo, on the serial kernel and on threads.

The paper specimen (``Specimen.paper(seed=--seed)``, 5443 discs) is compressed isotropically to
``--p`` kPa with ``P_s = --p-s`` N at the quick fidelity (``TriaxialCell.compress``: 20-step
``Simulation.run`` requests with the Python servo in between, as a user's test runs). Variants:
the serial kernel (``threads=None``), the parallel kernel on 1 thread and on ``--threads``, and with
``--before DIR`` (a copy of ``dem_lab/core`` from an earlier commit, e.g. ``git archive <commit>
dem_lab/core | tar -x -C /tmp/before``, then ``--before /tmp/before/dem_lab/core``) that copy's
parallel kernel on ``--threads``. The variants run in turn, ``--repeat`` rounds; the median time
per DEM step of each and their ratios are printed with each variant's step count and final void
ratio (equal step counts and void ratios: the same result).

Usage::

    python benchmarks/cell_threads.py [--threads 2] [--repeat 3] [--n 5443] [--before DIR] [--out FILE.json]

A small run (the tests' smoke run): ``--n 80 --repeat 1 --p 5``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import statistics
import time
from pathlib import Path

from dem_lab import Fidelity, Specimen, TriaxialCell
from dem_lab.bench.batch import load_core
from dem_lab.bench.machine import machine_info
from dem_lab.core import simulation
from dem_lab.specimen import PAPER_N


def compress(spec, threads, kernel_module, p_kpa: float, p_s: float) -> dict:
    """Compress a fresh cell on ``spec`` with ``kernel_module``'s step kernels; time and result."""
    own = simulation.parallel
    simulation.parallel = kernel_module  # Simulation.run picks its kernel from this module
    try:
        cell = TriaxialCell(spec, fidelity=Fidelity.quick(), progress=False)
        cell.sim.threads = threads
        cell.set_adhesion(p_s)
        steps0, t0 = cell.sim.step_count, time.perf_counter()
        cell.compress(p=p_kpa)
        seconds = time.perf_counter() - t0
    finally:
        simulation.parallel = own
    steps = cell.sim.step_count - steps0
    return {"seconds": seconds, "steps": steps, "us_per_step": seconds / steps * 1e6,
            "e_final": float(cell.results.e[-1])}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n", type=int, default=PAPER_N, help=f"discs (default: the paper specimen's {PAPER_N})")
    ap.add_argument("--p", type=float, default=50.0, help="isotropic stress to reach (kPa)")
    ap.add_argument("--p-s", type=float, default=5.0, help="adhesive force per contact (N)")
    ap.add_argument("--before", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    spec = Specimen.paper(n=args.n, seed=args.seed)
    t = args.threads
    variants = {"serial": (None, simulation.parallel), "parallel_1": (1, simulation.parallel),
                f"parallel_{t}": (t, simulation.parallel)}
    if args.before is not None:
        before = load_core(args.before)
        variants[f"before_parallel_{t}"] = (t, importlib.import_module(before.__name__ + ".parallel"))
    runs = {k: [] for k in variants}
    for _ in range(args.repeat):
        for name, (threads, module) in variants.items():
            runs[name].append(compress(spec, threads, module, args.p, args.p_s))
            r = runs[name][-1]
            print(f"{name:>20}: {r['steps']} steps, {r['us_per_step']:.1f} us/step, e = {r['e_final']:.6f}",
                  flush=True)
    med = {k: statistics.median(r["us_per_step"] for r in v) for k, v in runs.items()}
    out = {"machine": machine_info(),
           "discs": spec.n, "p_kpa": args.p, "p_s_N": args.p_s, "fidelity": "quick", "runs": runs,
           "median_us_per_step": med,
           f"speedup_{t}_over_serial": med["serial"] / med[f"parallel_{t}"],
           f"speedup_{t}_over_1": med["parallel_1"] / med[f"parallel_{t}"]}
    if args.before is not None:
        out[f"after_over_before_{t}_threads"] = med[f"before_parallel_{t}"] / med[f"parallel_{t}"]
    for k, v in out.items():
        if k.startswith(("speedup", "after")):
            print(f"{k}: {v:.3f}")
    if args.out:
        args.out.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
